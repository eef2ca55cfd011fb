<?xml version="1.0"?>
<!--
  X quadrotor of the paper's Table 1 for the sitl_bridge SITL bridge.

  Units: JSBSim works in US customary units. Every number below that is not tagged with a
  unit attribute JSBSim converts is in lbf, lbf ft, ft or slug. In particular an
  external_reactions force magnitude is lbf and a moment magnitude is lbf ft whatever a
  `unit` attribute says, so the functions below convert explicitly:
    1 N = 0.224808943 lbf, 1 N m = 0.737562149 lbf ft.

  Frames: <location> is in JSBSim's structural frame (X aft, Y right, Z up). Body forces and
  moments (frame="BODY") are in the body frame (X forward, Y right, Z down, i.e. FRD).

  Rotor numbering (FRD body):        structural location:
    1 rear-right  (x=-0.24, y=+0.24)   x=+0.24, y=+0.24
    2 rear-left   (x=-0.24, y=-0.24)   x=+0.24, y=-0.24
    3 front-left  (x=+0.24, y=-0.24)   x=-0.24, y=-0.24
    4 front-right (x=+0.24, y=+0.24)   x=-0.24, y=+0.24
  Rotors 2 and 4 turn counter-clockwise seen from above, 1 and 3 clockwise.

  Inputs (written by sitl_bridge/sim/fdm.py):
    fcs/rotorN-cmd-rad_sec     rotor speed command, rad/s (N = 1..4)
    fcs/rotor-tau-sec          rotor time constant, s (default 0.0125)
    fcs/dist-moment-x-nm, -y-, -z-   external disturbance torque, N m, body FRD
  Outputs:
    propulsion/rotorN-rad_sec  rotor speed after clip [0, 800] and first-order lag, rad/s
    propulsion/rotorN-thrust-lbf     C_T w^2, lbf
    fcs/yaw-reaction-lbfft, fcs/gyro-moment-x-lbfft, fcs/gyro-moment-y-lbfft
  Model constants (readable properties so that the Python side uses the plant's values):
    model/ct-n-per-rad2_s2 (1.227e-5), model/cm-nm-per-rad2_s2 (2.215e-7),
    model/jr-kg_m2 (2.13e-4), model/arm-m (0.24), model/rotor-max-rad_sec (800),
    model/drag-n-per-m_s (0.2)
-->
<fdm_config name="quadrotor" version="2.0" release="BETA"
            xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance">

  <fileheader>
    <author>sitl_bridge</author>
    <description>X quadrotor, Table 1 of the ADRC/DDPG attitude control paper</description>
  </fileheader>

  <metrics>
    <!-- Only used by the Milspec/Tustin turbulence (span) and as reference values. -->
    <wingarea unit="M2"> 0.2304 </wingarea>
    <wingspan unit="M"> 0.68 </wingspan>
    <chord unit="M"> 0.34 </chord>
    <htailarea unit="M2"> 0 </htailarea>
    <htailarm unit="M"> 0 </htailarm>
    <vtailarea unit="M2"> 0 </vtailarea>
    <vtailarm unit="M"> 0 </vtailarm>
    <location name="AERORP" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
    <location name="EYEPOINT" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
    <location name="VRP" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
  </metrics>

  <mass_balance>
    <!-- Table 1: m = 1.4 kg, Jxx = Jyy = 0.01724 kg m^2. Jzz is not in the paper:
         Jzz = 1.33 Jxx = 0.0229292 kg m^2 (inertias given in slug ft^2, 1 slug ft^2 =
         1.35581795 kg m^2, so that they read back exactly), the izz/ixx ratio of JSBSim's own F450 model
         (also a 1.4 kg quadrotor). fdm.py rewrites these three numbers, emptywt and the CG
         location for payload scenarios (mass scale k_m, inertia scale k_J, CG offset). -->
    <ixx unit="SLUG*FT2"> 0.01271557144 </ixx>  <!-- 0.01724 kg m^2 -->
    <iyy unit="SLUG*FT2"> 0.01271557144 </iyy>  <!-- 0.01724 kg m^2 -->
    <izz unit="SLUG*FT2"> 0.01691171001 </izz>  <!-- 0.0229292 kg m^2 -->
    <ixy unit="SLUG*FT2"> 0 </ixy>
    <ixz unit="SLUG*FT2"> 0 </ixz>
    <iyz unit="SLUG*FT2"> 0 </iyz>
    <emptywt unit="KG"> 1.4 </emptywt>
    <location name="CG" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
  </mass_balance>

  <ground_reactions>
    <!-- Four stiff, well damped skid points 0.1 m below the rotors (structural z = -0.1).
         k = 1000 N/m and c = 40 N s/m per point: about 3.4 mm static deflection, close to
         critically damped for a quarter of the mass, so it rests without bouncing. -->
    <contact type="STRUCTURE" name="LEG1">
      <location unit="M"> <x> 0.24 </x> <y> 0.24 </y> <z> -0.1 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 1000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 40 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="LEG2">
      <location unit="M"> <x> 0.24 </x> <y> -0.24 </y> <z> -0.1 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 1000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 40 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="LEG3">
      <location unit="M"> <x> -0.24 </x> <y> -0.24 </y> <z> -0.1 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 1000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 40 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="LEG4">
      <location unit="M"> <x> -0.24 </x> <y> 0.24 </y> <z> -0.1 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 1000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 40 </damping_coeff>
    </contact>
  </ground_reactions>

  <propulsion/>

  <system name="rotors">
    <property value="0.0125"> fcs/rotor-tau-sec </property>
    <property value="0.0"> propulsion/rotor1-rad_sec </property>
    <property value="0.0"> propulsion/rotor2-rad_sec </property>
    <property value="0.0"> propulsion/rotor3-rad_sec </property>
    <property value="0.0"> propulsion/rotor4-rad_sec </property>

    <property value="0.0"> fcs/rotor1-cmd-rad_sec </property>
    <property value="0.0"> fcs/rotor2-cmd-rad_sec </property>
    <property value="0.0"> fcs/rotor3-cmd-rad_sec </property>
    <property value="0.0"> fcs/rotor4-cmd-rad_sec </property>
    <property value="0.0"> fcs/dist-moment-x-nm </property>
    <property value="0.0"> fcs/dist-moment-y-nm </property>
    <property value="0.0"> fcs/dist-moment-z-nm </property>
    <property value="1.227e-5"> model/ct-n-per-rad2_s2 </property>
    <property value="2.215e-7"> model/cm-nm-per-rad2_s2 </property>
    <property value="2.13e-4"> model/jr-kg_m2 </property>
    <property value="0.24"> model/arm-m </property>
    <property value="800.0"> model/rotor-max-rad_sec </property>
    <property value="0.2"> model/drag-n-per-m_s </property>

    <channel name="rotor speed">
      <!-- Command clipped to [0, 800] rad/s (PX4 SITL iris maxRotVelocity), then a first
           order lag 1/(tau s + 1), tau = fcs/rotor-tau-sec (PX4 SITL iris timeConstantUp
           0.0125 s), changeable at run time. The lag is the exact discrete solution for a
           command held over the step, y[n] = a y[n-1] + (1 - a) u[n], a = exp(-dt / tau),
           written as an fcs_function that reads its own previous output (JSBSim's
           lag_filter uses Tustin, whose step response lags by half a step). The state is the
           property propulsion/rotorN-rad_sec itself, so it can be initialised by writing it. -->
      <fcs_function name="fcs/rotor-lag-a">
        <function> <exp> <product> <value> -1 </value>
          <quotient> <property> simulation/dt </property> <property> fcs/rotor-tau-sec </property> </quotient>
        </product> </exp> </function>
      </fcs_function>
      <pure_gain name="rotor1-clip">
        <input> fcs/rotor1-cmd-rad_sec </input> <gain> 1.0 </gain>
        <clipto> <min> 0.0 </min> <max> model/rotor-max-rad_sec </max> </clipto>
      </pure_gain>
      <fcs_function name="rotor1-lag">
        <function> <sum>
          <product> <property> fcs/rotor-lag-a </property> <property> propulsion/rotor1-rad_sec </property> </product>
          <product> <difference> <value> 1 </value> <property> fcs/rotor-lag-a </property> </difference>
            <property> fcs/rotor1-clip </property> </product>
        </sum> </function>
        <output> propulsion/rotor1-rad_sec </output>
      </fcs_function>
      <pure_gain name="rotor2-clip">
        <input> fcs/rotor2-cmd-rad_sec </input> <gain> 1.0 </gain>
        <clipto> <min> 0.0 </min> <max> model/rotor-max-rad_sec </max> </clipto>
      </pure_gain>
      <fcs_function name="rotor2-lag">
        <function> <sum>
          <product> <property> fcs/rotor-lag-a </property> <property> propulsion/rotor2-rad_sec </property> </product>
          <product> <difference> <value> 1 </value> <property> fcs/rotor-lag-a </property> </difference>
            <property> fcs/rotor2-clip </property> </product>
        </sum> </function>
        <output> propulsion/rotor2-rad_sec </output>
      </fcs_function>
      <pure_gain name="rotor3-clip">
        <input> fcs/rotor3-cmd-rad_sec </input> <gain> 1.0 </gain>
        <clipto> <min> 0.0 </min> <max> model/rotor-max-rad_sec </max> </clipto>
      </pure_gain>
      <fcs_function name="rotor3-lag">
        <function> <sum>
          <product> <property> fcs/rotor-lag-a </property> <property> propulsion/rotor3-rad_sec </property> </product>
          <product> <difference> <value> 1 </value> <property> fcs/rotor-lag-a </property> </difference>
            <property> fcs/rotor3-clip </property> </product>
        </sum> </function>
        <output> propulsion/rotor3-rad_sec </output>
      </fcs_function>
      <pure_gain name="rotor4-clip">
        <input> fcs/rotor4-cmd-rad_sec </input> <gain> 1.0 </gain>
        <clipto> <min> 0.0 </min> <max> model/rotor-max-rad_sec </max> </clipto>
      </pure_gain>
      <fcs_function name="rotor4-lag">
        <function> <sum>
          <product> <property> fcs/rotor-lag-a </property> <property> propulsion/rotor4-rad_sec </property> </product>
          <product> <difference> <value> 1 </value> <property> fcs/rotor-lag-a </property> </difference>
            <property> fcs/rotor4-clip </property> </product>
        </sum> </function>
        <output> propulsion/rotor4-rad_sec </output>
      </fcs_function>
    </channel>

    <channel name="rotor forces and moments">
      <!-- Thrust F_i = C_T w_i^2, converted N -> lbf. -->
      <fcs_function name="propulsion/rotor1-thrust-lbf">
        <function> <product> <value> 0.224808943 </value> <property> model/ct-n-per-rad2_s2 </property>
          <property> propulsion/rotor1-rad_sec </property> <property> propulsion/rotor1-rad_sec </property>
        </product> </function>
      </fcs_function>
      <fcs_function name="propulsion/rotor2-thrust-lbf">
        <function> <product> <value> 0.224808943 </value> <property> model/ct-n-per-rad2_s2 </property>
          <property> propulsion/rotor2-rad_sec </property> <property> propulsion/rotor2-rad_sec </property>
        </product> </function>
      </fcs_function>
      <fcs_function name="propulsion/rotor3-thrust-lbf">
        <function> <product> <value> 0.224808943 </value> <property> model/ct-n-per-rad2_s2 </property>
          <property> propulsion/rotor3-rad_sec </property> <property> propulsion/rotor3-rad_sec </property>
        </product> </function>
      </fcs_function>
      <fcs_function name="propulsion/rotor4-thrust-lbf">
        <function> <product> <value> 0.224808943 </value> <property> model/ct-n-per-rad2_s2 </property>
          <property> propulsion/rotor4-rad_sec </property> <property> propulsion/rotor4-rad_sec </property>
        </product> </function>
      </fcs_function>

      <!-- Net rotor speed of the paper, Omega = -w1 + w2 - w3 + w4, rad/s. -->
      <fcs_function name="propulsion/rotor-omega-net-rad_sec">
        <function> <sum>
          <product> <value> -1 </value> <property> propulsion/rotor1-rad_sec </property> </product>
          <property> propulsion/rotor2-rad_sec </property>
          <product> <value> -1 </value> <property> propulsion/rotor3-rad_sec </property> </product>
          <property> propulsion/rotor4-rad_sec </property>
        </sum> </function>
      </fcs_function>

      <!-- Yaw reaction torque C_M (w2^2 + w4^2 - w1^2 - w3^2) about body +z (FRD), lbf ft. -->
      <fcs_function name="fcs/yaw-reaction-lbfft">
        <function> <product> <value> 0.737562149 </value> <property> model/cm-nm-per-rad2_s2 </property>
          <sum>
            <pow> <property> propulsion/rotor2-rad_sec </property> <value> 2 </value> </pow>
            <pow> <property> propulsion/rotor4-rad_sec </property> <value> 2 </value> </pow>
            <product> <value> -1 </value>
              <pow> <property> propulsion/rotor1-rad_sec </property> <value> 2 </value> </pow> </product>
            <product> <value> -1 </value>
              <pow> <property> propulsion/rotor3-rad_sec </property> <value> 2 </value> </pow> </product>
          </sum>
        </product> </function>
      </fcs_function>

      <!-- Gyroscopic moment of the rotors, spin axis body z: M = [+J_r q Omega, -J_r p Omega, 0]
           (N m -> lbf ft). This is -omega x h with h = (0, 0, -J_r Omega) in FRD (rotors 2, 4
           spin counter-clockwise seen from above, angular momentum up = -z). The paper's
           Formula 1 prints q in both rows; the physical cross product has p in the pitch
           row, which is what is implemented here. -->
      <fcs_function name="fcs/gyro-moment-x-lbfft">
        <function> <product> <value> 0.737562149 </value> <property> model/jr-kg_m2 </property>
          <property> velocities/q-rad_sec </property> <property> propulsion/rotor-omega-net-rad_sec </property>
        </product> </function>
      </fcs_function>
      <fcs_function name="fcs/gyro-moment-y-lbfft">
        <function> <product> <value> -0.737562149 </value> <property> model/jr-kg_m2 </property>
          <property> velocities/p-rad_sec </property> <property> propulsion/rotor-omega-net-rad_sec </property>
        </product> </function>
      </fcs_function>

      <!-- Total body moments (gyro + yaw reaction + disturbance), lbf ft. -->
      <fcs_function name="fcs/moment-x-lbfft">
        <function> <sum> <property> fcs/gyro-moment-x-lbfft </property>
          <product> <value> 0.737562149 </value> <property> fcs/dist-moment-x-nm </property> </product>
        </sum> </function>
      </fcs_function>
      <fcs_function name="fcs/moment-y-lbfft">
        <function> <sum> <property> fcs/gyro-moment-y-lbfft </property>
          <product> <value> 0.737562149 </value> <property> fcs/dist-moment-y-nm </property> </product>
        </sum> </function>
      </fcs_function>
      <fcs_function name="fcs/moment-z-lbfft">
        <function> <sum> <property> fcs/yaw-reaction-lbfft </property>
          <product> <value> 0.737562149 </value> <property> fcs/dist-moment-z-nm </property> </product>
        </sum> </function>
      </fcs_function>
    </channel>
  </system>

  <external_reactions>
    <force name="rotor1" frame="BODY">
      <function> <property> propulsion/rotor1-thrust-lbf </property> </function>
      <location unit="M"> <x> 0.24 </x> <y> 0.24 </y> <z> 0 </z> </location>
      <direction> <x> 0 </x> <y> 0 </y> <z> -1 </z> </direction>
    </force>
    <force name="rotor2" frame="BODY">
      <function> <property> propulsion/rotor2-thrust-lbf </property> </function>
      <location unit="M"> <x> 0.24 </x> <y> -0.24 </y> <z> 0 </z> </location>
      <direction> <x> 0 </x> <y> 0 </y> <z> -1 </z> </direction>
    </force>
    <force name="rotor3" frame="BODY">
      <function> <property> propulsion/rotor3-thrust-lbf </property> </function>
      <location unit="M"> <x> -0.24 </x> <y> -0.24 </y> <z> 0 </z> </location>
      <direction> <x> 0 </x> <y> 0 </y> <z> -1 </z> </direction>
    </force>
    <force name="rotor4" frame="BODY">
      <function> <property> propulsion/rotor4-thrust-lbf </property> </function>
      <location unit="M"> <x> -0.24 </x> <y> 0.24 </y> <z> 0 </z> </location>
      <direction> <x> 0 </x> <y> 0 </y> <z> -1 </z> </direction>
    </force>
    <moment name="moment-x" frame="BODY">
      <function> <property> fcs/moment-x-lbfft </property> </function>
      <direction> <x> 1 </x> <y> 0 </y> <z> 0 </z> </direction>
    </moment>
    <moment name="moment-y" frame="BODY">
      <function> <property> fcs/moment-y-lbfft </property> </function>
      <direction> <x> 0 </x> <y> 1 </y> <z> 0 </z> </direction>
    </moment>
    <moment name="moment-z" frame="BODY">
      <function> <property> fcs/moment-z-lbfft </property> </function>
      <direction> <x> 0 </x> <y> 0 </y> <z> 1 </z> </direction>
    </moment>
  </external_reactions>

  <aerodynamics>
    <!-- Simple linear in-plane (rotor) drag, D = -c v_air with c = 0.2 N/(m/s) on the body
         x and y axes only, so wind and gusts push the vehicle. No vertical drag (so a free
         fall is a pure g, and hover is unaffected). Translational drag through the CG gives
         no attitude torque: wind only moves the vehicle, it does not tilt it.
         1 N/(m/s) = 0.224808943 * 0.3048 = 0.0685218 lbf/(ft/s). -->
    <axis name="X">
      <function name="aero/force/drag-x-lbf">
        <product> <value> -0.0685218 </value> <property> model/drag-n-per-m_s </property>
          <property> velocities/u-aero-fps </property> </product>
      </function>
    </axis>
    <axis name="Y">
      <function name="aero/force/drag-y-lbf">
        <product> <value> -0.0685218 </value> <property> model/drag-n-per-m_s </property>
          <property> velocities/v-aero-fps </property> </product>
      </function>
    </axis>
    <axis name="Z">
      <function name="aero/force/drag-z-lbf"> <value> 0 </value> </function>
    </axis>
    <!-- No aerodynamic moments; declared so that JSBSim does not announce its default. -->
    <axis name="ROLL"> <function name="aero/moment/roll-lbfft"> <value> 0 </value> </function> </axis>
    <axis name="PITCH"> <function name="aero/moment/pitch-lbfft"> <value> 0 </value> </function> </axis>
    <axis name="YAW"> <function name="aero/moment/yaw-lbfft"> <value> 0 </value> </function> </axis>
  </aerodynamics>
</fdm_config>
