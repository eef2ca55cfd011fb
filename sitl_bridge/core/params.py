"""Nominal quadrotor parameters (the paper's Table 1) as the controller knows them.

These are the numbers a flight controller is configured with. The simulated plant lives in
``aircraft/quadrotor/quadrotor.xml``; ``tests/sim`` checks that the two agree in the nominal
case, and payload scenarios make the plant differ from this on purpose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: Standard gravity used by the controller's nominal model, m/s^2 (the paper's g = 9.8 is
#: rounded; JSBSim's own gravity model gives about 9.81 near the ground).
G_M_S2 = 9.80665


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical parameters of the X quadrotor, SI units.

    Rotor layout (FRD body frame, the paper's mixer of Section 2.1):
    rotor 1 rear-right, 2 rear-left, 3 front-left, 4 front-right, each at
    (+-arm_m, +-arm_m) so that ``arm_m`` is the roll and pitch moment arm.
    Rotors 2 and 4 turn counter-clockwise seen from above (their reaction torque yaws the
    body nose-right, +z FRD), rotors 1 and 3 clockwise.
    """

    mass_kg: float = 1.4  # Table 1
    jxx_kg_m2: float = 0.01724  # Table 1
    jyy_kg_m2: float = 0.01724  # Table 1
    # Not in the paper: JSBSim's F450 (also 1.4 kg) has izz/ixx = 1.33.
    jzz_kg_m2: float = 0.01724 * 1.33
    arm_m: float = 0.24  # Table 1 "radius", used as the moment arm of U2, U3
    ct_n_per_rad2_s2: float = 1.227e-5  # thrust coefficient, N/(rad/s)^2
    cm_nm_per_rad2_s2: float = 2.215e-7  # reaction-torque coefficient, N m/(rad/s)^2
    jr_kg_m2: float = 2.13e-4  # rotor + propeller inertia, kg m^2
    # Rotor lag: the paper's model (Formula 1) has none. 5 ms keeps the fixed-gain ADRC of the
    # paper (w_o = 111 rad/s) close to the paper's figures; PX4's SITL Gazebo iris uses
    # 12.5 ms (timeConstantUp), with which that ADRC rings at about 10 Hz (see the
    # slow-rotors scenario). Speed limit: the iris's maxRotVelocity, 800 rad/s (T/W 2.29).
    rotor_time_constant_s: float = 0.005
    rotor_min_rad_s: float = 0.0
    rotor_max_rad_s: float = 800.0

    @property
    def hover_rotor_rad_s(self) -> float:
        """Rotor speed at which four rotors carry the weight, rad/s (528.7 for Table 1)."""
        return math.sqrt(self.mass_kg * G_M_S2 / (4.0 * self.ct_n_per_rad2_s2))

    @property
    def b_roll(self) -> float:
        """Control gain of the roll channel, (rad/s^2)/N: arm / Jxx (13.92)."""
        return self.arm_m / self.jxx_kg_m2

    @property
    def b_pitch(self) -> float:
        """Control gain of the pitch channel, (rad/s^2)/N: arm / Jyy (13.92)."""
        return self.arm_m / self.jyy_kg_m2

    @property
    def b_yaw(self) -> float:
        """Control gain of the yaw channel, (rad/s^2)/(N m): 1 / Jzz (yaw u is a torque)."""
        return 1.0 / self.jzz_kg_m2

    @property
    def rotor_max_thrust_n(self) -> float:
        """Thrust of one rotor at its speed limit, N."""
        return self.ct_n_per_rad2_s2 * self.rotor_max_rad_s**2


NOMINAL = QuadrotorParams()
