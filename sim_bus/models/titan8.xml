<!--
  TITAN-VIII-like sprawling-leg quadruped: the plant of the simulator (sim_bus).

  This model is deliberately separate from the controller's robot model
  (titan_daemon.config.RobotConfig): on the real robot they differ too. The paper
  (Kurazume, Yoneda, Hirose 2002) gives no masses, link lengths or joint ranges, so
  EVERY number below is an approximation chosen to keep the paper's stance geometry
  (support diagonal about 30 deg from the lateral axis, body height 0.25 m, about 19 kg)
  and to match the config defaults. Sources per value:
    body 11 kg box 0.50 x 0.30 x 0.10 m ............ config defaults (approximation)
    hip yaw axes at (+-0.20, +-0.15, 0) m ........... config defaults (approximation)
    coxa 0.06 m / 0.5 kg, thigh 0.25 m / 1.0 kg,
    shank 0.28 m / 0.45 kg + foot 0.05 kg ........... config defaults (approximation)
    link inertias ................................... uniform capsules (approximation)
    joint ranges: config soft limits widened by 0.1 rad (mechanical stops; approximation)
    armature 0.01 kg m^2, damping 0.05 N m s/rad .... guess for a geared wire-pulley drive
    sole: 4 contact spheres (r 6 mm) on a 0.052 x 0.052 m square, chosen so that a body
          tilted about the support diagonal in two-leg support and released recovers by
          itself below about 8 deg (paper Sec. 4.1). Measured on this model with the
          support legs held by PD: 8.1 deg at kp 150 N m/rad (7.7 at kp 80, 8.2 at kp 300);
          tests/test_sim_sole.py checks 7 deg recovers and 9.5 deg does not.
    ankle restriction: stiff equality (solref 0.005, solimp 0.99): the sole tilts less
          than 0.05 deg under a standing leg's load (a guess: the real linkage is stiff)
    shank collision capsule ends 35 mm short of the sole point so that only the sole
          touches the ground in stance (the shank points down and inward there)
    friction 1.0 sole/ground, 0.5 other parts ....... guess (rubber soles)
  Items set at load time by sim_bus/plant.py: timestep (sim.physics_dt_s), actuator
  force ranges (the joints' MIT torque ranges), the terrain (sim.terrain), the initial pose,
  a payload (sim.payload_kg), every robot mass and inertia times sim.mass_scale.

  Conventions (shared with the controller, titan_daemon/control/kinematics.py):
    body frame x forward, y left, z up, origin at the body centre;
    j1 hip_yaw about +z, q1 = 0: leg plane points straight outward (+y left, -y right),
      positive q1 counter-clockwise seen from above;
    j2 hip_pitch at coxa 0.06 m along the leg plane, q2 = thigh elevation (positive up):
      the hinge axis is u x z, i.e. +x for a left leg and -x for a right leg;
    j3 knee at thigh 0.25 m, q3 relative to the thigh, same sense and axis as j2;
    the sole point is at shank 0.28 m along the shank (foot body origin).
  The ankle is passive and mechanically restricted so that the sole stays parallel to
  the body (paper Sec. 4.1): a fixed-tendon equality q2 + q3 + q_ankle = 0 per leg.
  The contact points' lowest points lie in the plane of the sole point, so the sole
  point touches the ground exactly where the controller's kinematics puts the foot.

  Actuators: one "general" actuator per joint with force = ctrl - kp*q - kd*qd and
  gain/bias parameters rewritten by the emulated MIT joint controllers at every command
  (sim_bus/nodes.py), so the PD law is evaluated by MuJoCo at every physics step
  (damping implicit with integrator implicitfast) and limited by forcerange.

  Collision filtering: robot geoms contype=1 conaffinity=0, terrain contype=0
  conaffinity=1, so the robot touches the terrain but never itself.
-->
<mujoco model="titan8_plant">
  <compiler angle="radian" autolimits="true"/>
  <!-- Speed, same physics: solver CG gives Newton's solution here (1-2 iterations at a
       stand or a walk) at 2-3 us less per step; with 34 geoms the midphase (bounding
       volume tree) costs more than it prunes (another 1.5 us of ~20). -->
  <option timestep="0.001" integrator="implicitfast" cone="pyramidal" solver="CG">
    <flag midphase="disable"/>
  </option>

  <default>
    <geom contype="1" conaffinity="0" friction="0.5 0.005 0.0001" group="1"/>
    <joint type="hinge" armature="0.01" damping="0.05"/>
    <site group="3"/>
    <default class="hip_yaw">
      <joint range="-1.1 1.1"/>
    </default>
    <default class="hip_pitch">
      <joint range="-1.3 1.6"/>
    </default>
    <default class="knee">
      <joint range="-2.7 0.3"/>
    </default>
    <default class="ankle">
      <joint armature="0.0005" damping="0.01" limited="false"/>
    </default>
    <default class="coxa">
      <geom type="capsule" size="0.03" mass="0.5" rgba="0.35 0.35 0.4 1"/>
    </default>
    <default class="thigh">
      <geom type="capsule" size="0.025" mass="1.0" rgba="0.7 0.7 0.75 1"/>
    </default>
    <default class="shank">
      <geom type="capsule" size="0.018" mass="0.45" rgba="0.7 0.7 0.75 1"/>
    </default>
    <default class="sole">
      <site size="0.005"/>
    </default>
    <default class="sole_pad">
      <!-- visual only: the pad the contact points stand for -->
      <geom type="box" size="0.032 0.032 0.004" pos="0 0 0.004" contype="0" conaffinity="0"
            rgba="0.1 0.1 0.1 1" group="2"/>
    </default>
    <default class="sole_point">
      <geom type="sphere" size="0.006" friction="1.0 0.005 0.0001" rgba="0.1 0.1 0.1 1"
            group="1"/>
    </default>
    <default class="terrain">
      <geom contype="0" conaffinity="1" friction="0.5 0.005 0.0001" group="0"
            rgba="0.55 0.6 0.55 1"/>
    </default>
    <!-- a stiff ankle restriction: under a standing leg's load the sole tilts < 0.05 deg -->
    <equality solref="0.005 1" solimp="0.99 0.999 0.001"/>
    <default class="mit">
      <general gaintype="fixed" gainprm="1" biastype="affine" biasprm="0 0 0"
               ctrllimited="false" forcelimited="true" forcerange="-18 18"/>
    </default>
  </default>

  <worldbody>
    <light name="sun" pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" class="terrain" type="plane" size="0 0 0.05"/>

    <body name="torso" pos="0 0 0.25">
      <freejoint name="root"/>
      <geom name="torso" type="box" size="0.25 0.15 0.05" mass="11" rgba="0.2 0.3 0.6 1"/>
      <site name="imu" pos="0 0 0"/>
      <!-- fl: hip at (0.2, 0.15, 0); outward is +y;
           pitch axes 1 0 0 so that positive q2, q3 raise the foot -->
      <body name="fl_coxa" pos="0.2 0.15 0">
        <joint name="fl_hip_yaw" class="hip_yaw" axis="0 0 1"/>
        <geom class="coxa" fromto="0 0 0 0 0.06 0"/>
        <body name="fl_thigh" pos="0 0.06 0">
          <joint name="fl_hip_pitch" class="hip_pitch" axis="1 0 0"/>
          <geom class="thigh" fromto="0 0 0 0 0.25 0"/>
          <body name="fl_shank" pos="0 0.25 0">
            <joint name="fl_knee" class="knee" axis="1 0 0"/>
            <geom class="shank" fromto="0 0 0 0 0.245 0"/>
            <body name="fl_foot" pos="0 0.28 0">
              <joint name="fl_ankle" class="ankle" axis="1 0 0"/>
              <inertial pos="0 0 0.005" mass="0.05" diaginertia="2e-5 2e-5 3e-5"/>
              <site name="fl_sole" class="sole"/>
              <geom class="sole_pad"/>
              <geom name="fl_sole_1" class="sole_point" pos="0.026 0.026 0.006"/>
              <geom name="fl_sole_2" class="sole_point" pos="-0.026 0.026 0.006"/>
              <geom name="fl_sole_3" class="sole_point" pos="-0.026 -0.026 0.006"/>
              <geom name="fl_sole_4" class="sole_point" pos="0.026 -0.026 0.006"/>
            </body>
          </body>
        </body>
      </body>
      <!-- fr: hip at (0.2, -0.15, 0); outward is -y;
           pitch axes -1 0 0 so that positive q2, q3 raise the foot -->
      <body name="fr_coxa" pos="0.2 -0.15 0">
        <joint name="fr_hip_yaw" class="hip_yaw" axis="0 0 1"/>
        <geom class="coxa" fromto="0 0 0 0 -0.06 0"/>
        <body name="fr_thigh" pos="0 -0.06 0">
          <joint name="fr_hip_pitch" class="hip_pitch" axis="-1 0 0"/>
          <geom class="thigh" fromto="0 0 0 0 -0.25 0"/>
          <body name="fr_shank" pos="0 -0.25 0">
            <joint name="fr_knee" class="knee" axis="-1 0 0"/>
            <geom class="shank" fromto="0 0 0 0 -0.245 0"/>
            <body name="fr_foot" pos="0 -0.28 0">
              <joint name="fr_ankle" class="ankle" axis="-1 0 0"/>
              <inertial pos="0 0 0.005" mass="0.05" diaginertia="2e-5 2e-5 3e-5"/>
              <site name="fr_sole" class="sole"/>
              <geom class="sole_pad"/>
              <geom name="fr_sole_1" class="sole_point" pos="0.026 0.026 0.006"/>
              <geom name="fr_sole_2" class="sole_point" pos="-0.026 0.026 0.006"/>
              <geom name="fr_sole_3" class="sole_point" pos="-0.026 -0.026 0.006"/>
              <geom name="fr_sole_4" class="sole_point" pos="0.026 -0.026 0.006"/>
            </body>
          </body>
        </body>
      </body>
      <!-- rl: hip at (-0.2, 0.15, 0); outward is +y;
           pitch axes 1 0 0 so that positive q2, q3 raise the foot -->
      <body name="rl_coxa" pos="-0.2 0.15 0">
        <joint name="rl_hip_yaw" class="hip_yaw" axis="0 0 1"/>
        <geom class="coxa" fromto="0 0 0 0 0.06 0"/>
        <body name="rl_thigh" pos="0 0.06 0">
          <joint name="rl_hip_pitch" class="hip_pitch" axis="1 0 0"/>
          <geom class="thigh" fromto="0 0 0 0 0.25 0"/>
          <body name="rl_shank" pos="0 0.25 0">
            <joint name="rl_knee" class="knee" axis="1 0 0"/>
            <geom class="shank" fromto="0 0 0 0 0.245 0"/>
            <body name="rl_foot" pos="0 0.28 0">
              <joint name="rl_ankle" class="ankle" axis="1 0 0"/>
              <inertial pos="0 0 0.005" mass="0.05" diaginertia="2e-5 2e-5 3e-5"/>
              <site name="rl_sole" class="sole"/>
              <geom class="sole_pad"/>
              <geom name="rl_sole_1" class="sole_point" pos="0.026 0.026 0.006"/>
              <geom name="rl_sole_2" class="sole_point" pos="-0.026 0.026 0.006"/>
              <geom name="rl_sole_3" class="sole_point" pos="-0.026 -0.026 0.006"/>
              <geom name="rl_sole_4" class="sole_point" pos="0.026 -0.026 0.006"/>
            </body>
          </body>
        </body>
      </body>
      <!-- rr: hip at (-0.2, -0.15, 0); outward is -y;
           pitch axes -1 0 0 so that positive q2, q3 raise the foot -->
      <body name="rr_coxa" pos="-0.2 -0.15 0">
        <joint name="rr_hip_yaw" class="hip_yaw" axis="0 0 1"/>
        <geom class="coxa" fromto="0 0 0 0 -0.06 0"/>
        <body name="rr_thigh" pos="0 -0.06 0">
          <joint name="rr_hip_pitch" class="hip_pitch" axis="-1 0 0"/>
          <geom class="thigh" fromto="0 0 0 0 -0.25 0"/>
          <body name="rr_shank" pos="0 -0.25 0">
            <joint name="rr_knee" class="knee" axis="-1 0 0"/>
            <geom class="shank" fromto="0 0 0 0 -0.245 0"/>
            <body name="rr_foot" pos="0 -0.28 0">
              <joint name="rr_ankle" class="ankle" axis="-1 0 0"/>
              <inertial pos="0 0 0.005" mass="0.05" diaginertia="2e-5 2e-5 3e-5"/>
              <site name="rr_sole" class="sole"/>
              <geom class="sole_pad"/>
              <geom name="rr_sole_1" class="sole_point" pos="0.026 0.026 0.006"/>
              <geom name="rr_sole_2" class="sole_point" pos="-0.026 0.026 0.006"/>
              <geom name="rr_sole_3" class="sole_point" pos="-0.026 -0.026 0.006"/>
              <geom name="rr_sole_4" class="sole_point" pos="0.026 -0.026 0.006"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <tendon>
    <fixed name="fl_sole_parallel">
      <joint joint="fl_hip_pitch" coef="1"/>
      <joint joint="fl_knee" coef="1"/>
      <joint joint="fl_ankle" coef="1"/>
    </fixed>
    <fixed name="fr_sole_parallel">
      <joint joint="fr_hip_pitch" coef="1"/>
      <joint joint="fr_knee" coef="1"/>
      <joint joint="fr_ankle" coef="1"/>
    </fixed>
    <fixed name="rl_sole_parallel">
      <joint joint="rl_hip_pitch" coef="1"/>
      <joint joint="rl_knee" coef="1"/>
      <joint joint="rl_ankle" coef="1"/>
    </fixed>
    <fixed name="rr_sole_parallel">
      <joint joint="rr_hip_pitch" coef="1"/>
      <joint joint="rr_knee" coef="1"/>
      <joint joint="rr_ankle" coef="1"/>
    </fixed>
  </tendon>

  <equality>
    <!-- sole parallel to the body: q2 + q3 + q_ankle = 0 (tendon length at qpos0) -->
    <tendon name="fl_sole_parallel" tendon1="fl_sole_parallel"/>
    <tendon name="fr_sole_parallel" tendon1="fr_sole_parallel"/>
    <tendon name="rl_sole_parallel" tendon1="rl_sole_parallel"/>
    <tendon name="rr_sole_parallel" tendon1="rr_sole_parallel"/>
  </equality>

  <actuator>
    <general name="fl_hip_yaw" joint="fl_hip_yaw" class="mit"/>
    <general name="fl_hip_pitch" joint="fl_hip_pitch" class="mit"/>
    <general name="fl_knee" joint="fl_knee" class="mit"/>
    <general name="fr_hip_yaw" joint="fr_hip_yaw" class="mit"/>
    <general name="fr_hip_pitch" joint="fr_hip_pitch" class="mit"/>
    <general name="fr_knee" joint="fr_knee" class="mit"/>
    <general name="rl_hip_yaw" joint="rl_hip_yaw" class="mit"/>
    <general name="rl_hip_pitch" joint="rl_hip_pitch" class="mit"/>
    <general name="rl_knee" joint="rl_knee" class="mit"/>
    <general name="rr_hip_yaw" joint="rr_hip_yaw" class="mit"/>
    <general name="rr_hip_pitch" joint="rr_hip_pitch" class="mit"/>
    <general name="rr_knee" joint="rr_knee" class="mit"/>
  </actuator>
</mujoco>
