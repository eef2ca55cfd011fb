"""Physics checks of the JSBSim quadrotor plant (real JSBSim, numbers asserted).

Note on JSBSim's step order: ``run()`` integrates the accelerations computed in the previous
frame first, so a change of input shows in the state one step later. Rates of change are
therefore measured between two states taken after at least one step, never from the state
at the instant of the change.

Angular accelerations are measured with the rotor lag already settled: ``set_rotor_speeds``
writes the rotor speeds as both command and lag state, so the differential thrust acts in
full from the first step (the lag itself is tested separately).
"""

from __future__ import annotations

import math

import pytest

from sitl_bridge.core.params import NOMINAL
from sitl_bridge.sim.fdm import (
    N_TO_LBF,
    NM_TO_LBFFT,
    SLUG_TO_KG,
    SLUGFT2_TO_KGM2,
    FDMConfig,
    QuadrotorFDM,
)

P = NOMINAL
ARM = P.arm_m
CT = P.ct_n_per_rad2_s2
CM = P.cm_nm_per_rad2_s2
JR = P.jr_kg_m2


@pytest.fixture(scope="module")
def fdm() -> QuadrotorFDM:
    """One nominal plant shared by the tests; each test calls reset() first."""
    plant = QuadrotorFDM()
    yield plant
    plant.close()


def _rate(fdm: QuadrotorFDM, attr: str, n: int = 5) -> float:
    """Mean d(attr)/dt over n steps, starting one step after the current instant."""
    fdm.step(1)
    a = getattr(fdm.state(), attr)
    fdm.step(n)
    b = getattr(fdm.state(), attr)
    return (b - a) / (n * fdm.dt_s)


def test_units_and_mass_properties(fdm: QuadrotorFDM) -> None:
    assert N_TO_LBF == pytest.approx(1.0 / 4.4482216152605, rel=1e-8)
    assert NM_TO_LBFFT == pytest.approx(N_TO_LBF / 0.3048, rel=1e-8)
    assert SLUG_TO_KG == pytest.approx(4.4482216152605 / 0.3048, rel=1e-8)
    assert SLUGFT2_TO_KGM2 == pytest.approx(SLUG_TO_KG * 0.3048**2, rel=1e-8)
    e = fdm.jsbsim_exec
    assert e["inertia/mass-slugs"] * SLUG_TO_KG == pytest.approx(1.4, rel=1e-6)
    assert fdm.mass_kg == pytest.approx(P.mass_kg, rel=1e-6)
    jxx, jyy, jzz = fdm.inertia_kg_m2
    assert jxx == pytest.approx(0.01724, rel=1e-6)
    assert jyy == pytest.approx(0.01724, rel=1e-6)
    assert jzz == pytest.approx(0.01724 * 1.33, rel=1e-6)
    assert e["model/ct-n-per-rad2_s2"] == CT
    assert e["model/cm-nm-per-rad2_s2"] == CM
    assert e["model/jr-kg_m2"] == JR
    assert fdm.dt_s == 0.001


def test_hover_holds_altitude(fdm: QuadrotorFDM) -> None:
    g = fdm.gravity_m_s2
    assert 9.77 < g < 9.83  # JSBSim's WGS84 gravity minus centrifugal at the equator
    w_h = fdm.hover_rotor_rad_s
    assert w_h == pytest.approx(math.sqrt(1.4 * g / (4 * CT)), rel=1e-6)
    assert w_h == pytest.approx(P.hover_rotor_rad_s, rel=2e-3)  # 528.7 with g = 9.8
    s0 = fdm.reset()
    assert s0.motor1_rad_s == pytest.approx(w_h)
    assert s0.alt_m == pytest.approx(10.0, abs=1e-6)
    assert s0.az_m_s2 == pytest.approx(-g, rel=1e-4)  # accelerometer reads -g in hover
    fdm.step(2000)
    s1 = fdm.state()
    assert s1.t_s == pytest.approx(2.0)
    assert abs(s1.down_m - s0.down_m) < 0.01
    assert abs(s1.vd_m_s) < 1e-3
    assert abs(s1.roll_rad) < 1e-6 and abs(s1.pitch_rad) < 1e-6


def test_free_fall() -> None:
    with QuadrotorFDM(FDMConfig(initial_altitude_m=100.0, initial_rotor_rad_s=0.0)) as f:
        s0 = f.state()
        assert s0.motor1_rad_s == 0.0
        f.step(500)
        s1 = f.state()
        acc = (s1.vd_m_s - s0.vd_m_s) / (s1.t_s - s0.t_s)
        assert acc == pytest.approx(f.gravity_m_s2, rel=5e-3)
        assert acc == pytest.approx(9.80665, rel=5e-3)
        assert abs(s1.az_m_s2) < 1e-6  # free fall: no specific force


def test_pitch_and_roll_differential_thrust(fdm: QuadrotorFDM) -> None:
    fdm.reset()
    w = fdm.hover_rotor_rad_s
    lo, hi = w - 20.0, w + 20.0
    d_f = 2 * CT * (hi**2 - lo**2)
    # Front rotors 3, 4 faster: nose up, q_dot = l dF / Jyy > 0.
    fdm.set_rotor_speeds(lo, lo, hi, hi)
    qdot = _rate(fdm, "q_rad_s")
    assert qdot > 0
    assert qdot == pytest.approx(ARM * d_f / P.jyy_kg_m2, rel=1e-2)
    # Left rotors 2, 3 faster: right side down, p_dot = l dF / Jxx > 0.
    fdm.reset()
    fdm.set_rotor_speeds(lo, hi, hi, lo)
    pdot = _rate(fdm, "p_rad_s")
    assert pdot > 0
    assert pdot == pytest.approx(ARM * d_f / P.jxx_kg_m2, rel=1e-2)


def test_yaw_reaction_torque(fdm: QuadrotorFDM) -> None:
    fdm.reset()
    w = fdm.hover_rotor_rad_s
    w1, w2, w3, w4 = w - 30.0, w + 30.0, w - 30.0, w + 30.0
    fdm.set_rotor_speeds(w1, w2, w3, w4)
    rdot = _rate(fdm, "r_rad_s")
    assert rdot > 0  # 2, 4 faster: nose right
    assert rdot == pytest.approx(CM * (w2**2 + w4**2 - w1**2 - w3**2) / P.jzz_kg_m2, rel=1e-2)


def test_disturbance_torque(fdm: QuadrotorFDM) -> None:
    m = (0.05, -0.08, 0.03)
    j = (P.jxx_kg_m2, P.jyy_kg_m2, P.jzz_kg_m2)
    for axis, attr in enumerate(("p_rad_s", "q_rad_s", "r_rad_s")):
        fdm.reset()
        torque = [0.0, 0.0, 0.0]
        torque[axis] = m[axis]
        fdm.set_disturbance_torque(*torque)
        assert _rate(fdm, attr) == pytest.approx(m[axis] / j[axis], rel=1e-2)
    fdm.set_disturbance_torque(0.0, 0.0, 0.0)


def test_inertia_scale_divides_pitch_response() -> None:
    results = []
    for k_j in (1.0, 1.5):
        with QuadrotorFDM(FDMConfig(inertia_scale=k_j)) as f:
            assert f.inertia_kg_m2[1] == pytest.approx(k_j * P.jyy_kg_m2, rel=1e-6)
            w = f.hover_rotor_rad_s
            f.set_rotor_speeds(w - 20, w - 20, w + 20, w + 20)
            results.append(_rate(f, "q_rad_s"))
    assert results[1] == pytest.approx(results[0] / 1.5, rel=1e-2)


def test_mass_scale_hover() -> None:
    with QuadrotorFDM() as f0:
        w0 = f0.hover_rotor_rad_s
    with QuadrotorFDM(FDMConfig(mass_scale=1.5)) as f:
        assert f.mass_kg == pytest.approx(1.5 * 1.4, rel=1e-6)
        assert f.hover_rotor_rad_s == pytest.approx(w0 * math.sqrt(1.5), rel=1e-6)
        s0 = f.state()
        assert s0.motor2_rad_s == pytest.approx(f.hover_rotor_rad_s)
        f.step(1000)
        s1 = f.state()
        assert abs(s1.down_m - s0.down_m) < 0.01 and abs(s1.vd_m_s) < 1e-3


def test_cg_offset_forward_pitches_nose_down() -> None:
    d = 0.01  # CG 1 cm forward of the rotor centre: thrust acts behind the CG
    with QuadrotorFDM(FDMConfig(cg_offset_m=(d, 0.0, 0.0))) as f:
        thrust = 4 * CT * f.hover_rotor_rad_s**2
        qdot = _rate(f, "q_rad_s")
        assert qdot == pytest.approx(-d * thrust / P.jyy_kg_m2, rel=1e-2)


def test_rotor_lag_step() -> None:
    with QuadrotorFDM() as f:
        tau = 0.0125
        w = f.hover_rotor_rad_s
        step = 100.0
        f.set_rotor_commands(w + step, w + step, w + step, w + step)
        frac = []
        for _ in range(13):
            f.step(1)
            frac.append((f.state().motor1_rad_s - w) / step)
        # exact discrete solution: sample n equals 1 - exp(-n dt / tau)
        for n, x in enumerate(frac, start=1):
            assert x == pytest.approx(1 - math.exp(-n * f.dt_s / tau), abs=1e-9)
        at_tau = frac[11] + 0.5 * (frac[12] - frac[11])  # t = 12.5 ms
        assert at_tau == pytest.approx(1 - math.exp(-1.0), rel=2e-2)
        # clip to [0, 800]
        f.set_rotor_commands(2000.0, -50.0, 800.0, 0.0)
        f.step(300)
        s = f.state()
        assert s.motor1_rad_s == pytest.approx(800.0, abs=1e-6)
        assert s.motor2_rad_s == pytest.approx(0.0, abs=1e-6)
    # time constant from the config, and changed at run time
    with QuadrotorFDM(FDMConfig(rotor_time_constant_s=0.02, initial_rotor_rad_s=0.0)) as f:
        f.set_rotor_commands(500.0, 500.0, 500.0, 500.0)
        f.step(20)
        assert f.state().motor3_rad_s / 500.0 == pytest.approx(1 - math.exp(-1.0), rel=1e-6)
        f.reset()
        f.set_rotor_time_constant(0.005)
        f.set_rotor_commands(500.0, 500.0, 500.0, 500.0)
        f.step(5)
        assert f.state().motor3_rad_s / 500.0 == pytest.approx(1 - math.exp(-1.0), rel=1e-6)


def _spin_up_and_release(fdm: QuadrotorFDM, torque_nm: tuple[float, float, float], speeds: tuple) -> tuple:
    """Build a body rate with a torque for 0.1 s, release it; return states 1 and 11 steps later."""
    fdm.reset()
    fdm.set_rotor_speeds(*speeds)
    fdm.set_disturbance_torque(*torque_nm)
    fdm.step(100)
    fdm.set_disturbance_torque(0.0, 0.0, 0.0)
    fdm.step(1)
    s0 = fdm.state()
    fdm.step(10)
    return s0, fdm.state()


def test_gyroscopic_moment(fdm: QuadrotorFDM) -> None:
    jxx, jyy, jzz = P.jxx_kg_m2, P.jyy_kg_m2, P.jzz_kg_m2
    w = fdm.hover_rotor_rad_s
    d = 50.0
    omega = -(w - d) + (w + d) - (w - d) + (w + d)  # 4 d = 200 rad/s
    speeds = (w - d, w + d, w - d, w + d)
    # Build a pitch rate q, release it and measure p_dot = J_r q Omega / Jxx (+ rigid-body coupling).
    s0, s1 = _spin_up_and_release(fdm, (0.0, 10.0 * jyy, 0.0), speeds)
    pdot = (s1.p_rad_s - s0.p_rad_s) / (s1.t_s - s0.t_s)
    q, r = 0.5 * (s0.q_rad_s + s1.q_rad_s), 0.5 * (s0.r_rad_s + s1.r_rad_s)
    gyro = JR * q * omega / jxx
    assert abs(gyro) > 0.1
    assert pdot == pytest.approx(gyro + (jyy - jzz) * q * r / jxx, rel=1e-2)
    # Build a roll rate p, measure q_dot = -J_r p Omega / Jyy (+ rigid-body coupling).
    s0, s1 = _spin_up_and_release(fdm, (10.0 * jxx, 0.0, 0.0), speeds)
    qdot = (s1.q_rad_s - s0.q_rad_s) / (s1.t_s - s0.t_s)
    p, r = 0.5 * (s0.p_rad_s + s1.p_rad_s), 0.5 * (s0.r_rad_s + s1.r_rad_s)
    gyro = -JR * p * omega / jyy
    assert abs(gyro) > 0.1
    assert qdot == pytest.approx(gyro + (jzz - jxx) * p * r / jyy, rel=1e-2)


def test_turbulence_seeded() -> None:
    def trace(seed: int) -> list:
        with QuadrotorFDM(FDMConfig(turbulence="moderate", seed=seed, wind_speed_m_s=3.0)) as f:
            out = []
            for _ in range(10):
                f.step(50)
                out.append(f.state())
            f.reset()
            again = []
            for _ in range(10):
                f.step(50)
                again.append(f.state())
            assert again == out  # reset restarts the same turbulence
            return out

    a, b, c = trace(7), trace(7), trace(8)
    assert a == b
    assert a != c
    assert abs(a[-1].vn_m_s - c[-1].vn_m_s) > 1e-4


def test_wind_pushes_downwind() -> None:
    with QuadrotorFDM(FDMConfig(wind_speed_m_s=5.0, wind_from_rad=0.0)) as f:
        s0 = f.state()
        assert s0.vn_m_s == 0.0
        f.step(100)
        s1 = f.state()
        # linear drag 0.2 N/(m/s): initial acceleration 0.2 * 5 / 1.4 m/s^2 southwards
        assert s1.vn_m_s / s1.t_s == pytest.approx(-0.2 * 5.0 / 1.4, rel=2e-2)
        f.step(900)
        s2 = f.state()
        assert s2.north_m < -0.2 and abs(s2.east_m) < 1e-6
        assert abs(s2.pitch_rad) < 1e-6  # drag through the CG: no attitude torque
    with QuadrotorFDM(FDMConfig(wind_speed_m_s=5.0, wind_from_rad=math.pi / 2)) as f:
        f.step(500)
        s = f.state()
        assert s.ve_m_s < -0.1 and abs(s.vn_m_s) < 1e-6


def test_rests_on_ground() -> None:
    with QuadrotorFDM(FDMConfig(initial_altitude_m=0.5, initial_rotor_rad_s=0.0)) as f:
        f.step(3000)
        s = f.state()
        assert 0.09 < s.alt_m < 0.1  # legs 0.1 m below the CG, a few mm of deflection
        assert abs(s.vd_m_s) < 1e-3
        assert abs(s.roll_rad) < 1e-3 and abs(s.pitch_rad) < 1e-3
        assert s.az_m_s2 == pytest.approx(-f.gravity_m_s2, rel=1e-3)
        assert abs(s.north_m) < 1e-3 and abs(s.east_m) < 1e-3


def test_quaternion_matches_euler(fdm: QuadrotorFDM) -> None:
    fdm.reset()
    fdm.set_disturbance_torque(0.02, 0.03, 0.01)
    fdm.step(300)
    fdm.set_disturbance_torque(0.0, 0.0, 0.0)
    s = fdm.state()
    assert s.qw**2 + s.qx**2 + s.qy**2 + s.qz**2 == pytest.approx(1.0, abs=1e-12)
    # roll from the quaternion (ZYX)
    roll = math.atan2(2 * (s.qw * s.qx + s.qy * s.qz), 1 - 2 * (s.qx**2 + s.qy**2))
    assert roll == pytest.approx(s.roll_rad, abs=1e-9)
    assert s.roll_rad > 0 and s.pitch_rad > 0 and s.yaw_rad > 0


# ------------------------------------------------------------ payload picked up or dropped in flight


def test_an_empty_payload_slot_flies_bit_for_bit_as_the_model_without_it() -> None:
    """The zero point mass changes nothing (the slot is added only for payload events anyway)."""
    runs = []
    for slot in (False, True):
        with QuadrotorFDM(FDMConfig(payload_slot=slot)) as f:
            w = f.hover_rotor_rad_s
            runs.append([f.advance(w - 15, w + 10, w + 15, w - 10, 1) for _ in range(300)])
    assert runs[0] == runs[1]


def test_picking_up_a_payload_at_hover_needs_its_weight_and_dropping_it_returns_to_m_g() -> None:
    m = 0.35
    with QuadrotorFDM(FDMConfig(payload_slot=True)) as f:
        g, big_m = f.gravity_m_s2, f.mass_kg
        w_empty = f.hover_rotor_rad_s
        f.set_payload(m, (0.0, 0.0, 0.0))
        f.step(1)
        mass, inertia, cg = f.mass_properties()
        assert mass == pytest.approx(big_m + m, rel=1e-6) and cg == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
        assert inertia == pytest.approx(f.inertia_kg_m2, rel=1e-9)  # a point mass at the CG adds no inertia
        # the empty vehicle's hover thrust now sinks it at m g / (M + m); the thrust of (M + m) g holds it
        f.set_rotor_speeds(*(w_empty,) * 4)
        assert -_rate(f, "vd_m_s", 50) == pytest.approx(-m * g / (big_m + m), rel=1e-2)
        f.reset()  # a reset flies without it
        assert f.mass_properties()[0] == pytest.approx(big_m, rel=1e-9)
        f.set_payload(m)
        w_loaded = math.sqrt((big_m + m) * g / (4 * CT))
        f.set_rotor_speeds(*(w_loaded,) * 4)
        assert abs(_rate(f, "vd_m_s", 50)) < 1e-3 * g
        f.set_payload(0.0)  # dropped
        f.step(1)
        assert f.mass_properties()[0] == pytest.approx(big_m, rel=1e-9)
        # (M + m) g lifts the empty vehicle at m g / M
        assert _rate(f, "vd_m_s", 50) == pytest.approx(-m * g / big_m, rel=1e-2)


@pytest.mark.parametrize("offset", [(0.1, 0.0, 0.0), (0.0, -0.08, 0.0)])
def test_an_offset_payload_torques_the_vehicle_by_m_g_cross_offset(offset: tuple[float, float, float]) -> None:
    """Open loop at the thrust (M + m) g: angular acceleration = (r x m g) / J about the new CG."""
    m = 0.3
    with QuadrotorFDM(FDMConfig(payload_slot=True)) as f:
        g, big_m = f.gravity_m_s2, f.mass_kg
        f.set_payload(m, offset)
        f.step(1)
        mass, (jxx, jyy, _), cg = f.mass_properties()
        assert cg == pytest.approx(tuple(m * c / (big_m + m) for c in offset), abs=1e-9)
        # parallel axes: the payload about the shifted CG, with the reduced mass M m / (M + m)
        mu = big_m * m / (big_m + m)
        assert jxx == pytest.approx(P.jxx_kg_m2 + mu * offset[1] ** 2, rel=1e-6)
        assert jyy == pytest.approx(P.jyy_kg_m2 + mu * offset[0] ** 2, rel=1e-6)
        f.set_rotor_speeds(*(math.sqrt(mass * g / (4 * CT)),) * 4)
        # weight m g (down, +z FRD) at r = offset: torque r x (0, 0, m g)
        torque = (offset[1] * m * g, -offset[0] * m * g)
        pdot = _rate(f, "p_rad_s")
        f.reset()
        f.set_payload(m, offset)
        f.set_rotor_speeds(*(math.sqrt(mass * g / (4 * CT)),) * 4)
        qdot = _rate(f, "q_rad_s")
        assert pdot == pytest.approx(torque[0] / jxx, rel=1e-2, abs=1e-6)
        assert qdot == pytest.approx(torque[1] / jyy, rel=1e-2, abs=1e-6)
        assert max(abs(pdot), abs(qdot)) > 10.0  # rad/s^2: the torque is there


def test_set_payload_needs_the_slot_and_a_mass_of_at_least_zero() -> None:
    with QuadrotorFDM() as f, pytest.raises(RuntimeError, match="payload_slot"):
        f.set_payload(0.1)
    with QuadrotorFDM(FDMConfig(payload_slot=True)) as f, pytest.raises(ValueError, match=">= 0"):
        f.set_payload(-0.1)
