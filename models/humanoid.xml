<!--
  streamprim humanoid: an upper body after Adonis (Fod, Mataric & Jenkins 2002, section 8):
  torso and head on a static base (pelvis and legs welded to the ground, so no balance
  control is needed), two arms. Units: metres, kilograms, seconds; angles below in degrees.

  The right arm's four hinges are exactly the kinematics convention of streamprim
  (docs/development.md): in the body frame X forward, Y right, Z down,
      R_shoulder = Ry(sfe) . Rx(-saa) . Rz(hr),   R_forearm = R_shoulder . Ry(er).
  MuJoCo's world is Z up (x forward, y left), so the upper arm body is rotated 180 degrees
  about x (quat "0 1 0 0"): its local axes are then the body frame's X forward, Y right,
  Z down. MuJoCo composes the joints of one body in the order written, each about the axis
  already moved by the ones before (intrinsic), so  sfe about +y, saa about -x, hr about +z
  give R_shoulder above; er about +y of the forearm body gives R_forearm.
  tests/test_sim_model.py checks the elbow, wrist and hand sites against
  streamprim.kinematics.forward.

  Segment lengths are streamprim.kinematics.Anthropometry()'s defaults: upper arm 30 cm,
  forearm 26 cm, hand 19 cm. Masses and inertias come from the geoms at human body density
  (1050 kg/m^3). Contacts are disabled, as in the paper's experiments (no collisions were
  involved). Every joint has a servo (streamprim.sim sets the gains and the targets); the
  values written here are only the fallback gains.
-->
<mujoco model="streamprim-humanoid">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>

  <visual>
    <global offwidth="1280" offheight="960"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0.05 0.05 0.05"/>
    <quality shadowsize="2048"/>
  </visual>

  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.32 0.36 0.42" rgb2="0.08 0.09 0.11" width="64" height="64"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.30 0.31 0.33" rgb2="0.24 0.25 0.27" width="256" height="256"/>
    <material name="floor" texture="grid" texrepeat="8 8" reflectance="0"/>
    <!-- the right arm is a saturated orange no other part uses: rendering tests look for it -->
    <material name="right_arm" rgba="0.95 0.40 0.05 1" specular="0.1" shininess="0.1"/>
    <material name="left_arm" rgba="0.55 0.58 0.62 1" specular="0.1" shininess="0.1"/>
    <material name="body" rgba="0.30 0.42 0.62 1" specular="0.1" shininess="0.1"/>
    <material name="head" rgba="0.62 0.66 0.72 1" specular="0.1" shininess="0.1"/>
    <material name="base" rgba="0.22 0.26 0.34 1" specular="0.1" shininess="0.1"/>
  </asset>

  <default>
    <geom density="1050" contype="0" conaffinity="0" material="body"/>
    <joint type="hinge" limited="true" damping="0.05" armature="0.005"/>
    <site size="0.012" rgba="1 1 1 0" group="4"/>
    <default class="right">
      <geom material="right_arm"/>
    </default>
    <default class="left">
      <geom material="left_arm"/>
    </default>
  </default>

  <worldbody>
    <light name="key" pos="2 -2 3.5" dir="-0.5 0.5 -1" diffuse="0.6 0.6 0.6" castshadow="true"/>
    <geom name="floor" type="plane" size="3 3 0.1" material="floor"/>
    <camera name="right_arm" pos="1.35 -2.4 1.8" xyaxes="0.873 0.487 0 -0.069 0.123 0.990" fovy="45"/>
    <camera name="front" pos="3.0 0 1.3" xyaxes="0 1 0 0 0 1" fovy="45"/>

    <!-- static base: pelvis and legs are part of the world (Adonis's static legs) -->
    <body name="pelvis" pos="0 0 0.95">
      <geom name="pelvis" type="capsule" fromto="0 -0.09 0 0 0.09 0" size="0.11" material="base"/>
      <geom name="r_thigh" type="capsule" fromto="0 -0.09 -0.02 0.01 -0.10 -0.45" size="0.07" material="base"/>
      <geom name="r_shin" type="capsule" fromto="0.01 -0.10 -0.47 0 -0.10 -0.87" size="0.05" material="base"/>
      <geom name="r_foot" type="box" pos="0.07 -0.10 -0.92" size="0.12 0.045 0.03" material="base"/>
      <geom name="l_thigh" type="capsule" fromto="0 0.09 -0.02 0.01 0.10 -0.45" size="0.07" material="base"/>
      <geom name="l_shin" type="capsule" fromto="0.01 0.10 -0.47 0 0.10 -0.87" size="0.05" material="base"/>
      <geom name="l_foot" type="box" pos="0.07 0.10 -0.92" size="0.12 0.045 0.03" material="base"/>

      <body name="torso" pos="0 0 0.05">
        <joint name="waist_flex" axis="0 1 0" range="-30 45"/>
        <joint name="waist_lat" axis="1 0 0" range="-25 25"/>
        <joint name="waist_twist" axis="0 0 1" range="-40 40"/>
        <geom name="abdomen" type="ellipsoid" pos="0 0 0.09" size="0.10 0.13 0.12"/>
        <geom name="chest" type="ellipsoid" pos="0 0 0.30" size="0.11 0.15 0.20"/>
        <geom name="shoulders" type="capsule" fromto="0 -0.16 0.44 0 0.16 0.44" size="0.05"/>

        <body name="head" pos="0 0 0.50">
          <joint name="neck_flex" axis="0 1 0" range="-40 50"/>
          <joint name="neck_turn" axis="0 0 1" range="-70 70"/>
          <geom name="neck" type="capsule" fromto="0 0 0 0 0 0.08" size="0.045" material="head"/>
          <geom name="head" type="sphere" pos="0.01 0 0.18" size="0.10" material="head"/>
          <geom name="nose" type="sphere" pos="0.105 0 0.18" size="0.02" material="head"/>
        </body>

        <!-- right arm, in the kinematics convention: local X forward, Y right, Z down -->
        <body name="r_upper_arm" childclass="right" pos="0 -0.20 0.44" quat="0 1 0 0">
          <joint name="r_sfe" axis="0 1 0" range="-60 180"/>
          <joint name="r_saa" axis="-1 0 0" range="-45 85"/>
          <joint name="r_hr" axis="0 0 1" range="-90 90"/>
          <site name="r_shoulder" pos="0 0 0"/>
          <geom name="r_deltoid" type="sphere" pos="0 0 0" size="0.055"/>
          <geom name="r_upper_arm" type="capsule" fromto="0 0 0 0 0 0.30" size="0.045"/>
          <body name="r_forearm" pos="0 0 0.30">
            <joint name="r_er" axis="0 1 0" range="0 150"/>
            <site name="r_elbow" pos="0 0 0"/>
            <geom name="r_forearm" type="capsule" fromto="0 0 0 0 0 0.26" size="0.035"/>
            <!-- no wrist DOF: the hand continues the forearm, palm facing the body (-Y) -->
            <geom name="r_hand" type="box" pos="0 0 0.355" size="0.042 0.014 0.095"/>
            <site name="r_wrist" pos="0 0 0.26"/>
            <site name="r_hand" pos="0 0 0.45"/>
          </body>
        </body>

        <!-- left arm, mirrored: abduction about +x and humeral rotation about -z -->
        <body name="l_upper_arm" childclass="left" pos="0 0.20 0.44" quat="0 1 0 0">
          <joint name="l_sfe" axis="0 1 0" range="-60 180"/>
          <joint name="l_saa" axis="1 0 0" range="-45 85"/>
          <joint name="l_hr" axis="0 0 -1" range="-90 90"/>
          <geom name="l_deltoid" type="sphere" pos="0 0 0" size="0.055"/>
          <geom name="l_upper_arm" type="capsule" fromto="0 0 0 0 0 0.30" size="0.045"/>
          <body name="l_forearm" pos="0 0 0.30">
            <joint name="l_er" axis="0 1 0" range="0 150"/>
            <geom name="l_forearm" type="capsule" fromto="0 0 0 0 0 0.26" size="0.035"/>
            <geom name="l_hand" type="box" pos="0 0 0.355" size="0.042 0.014 0.095"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <!-- one servo per joint; kp/kv here are placeholders, streamprim.sim.servo sets the gains.
       ctrl = q_des + (kd/kp) qdot_des turns force = kp (ctrl - q) - kv qdot into
       the paper's eq. 13, tau = kp (q_des - q) + kd (qdot_des - qdot), with kv = kd. -->
  <actuator>
    <position name="r_sfe" joint="r_sfe" kp="300" kv="20"/>
    <position name="r_saa" joint="r_saa" kp="300" kv="20"/>
    <position name="r_hr" joint="r_hr" kp="150" kv="8"/>
    <position name="r_er" joint="r_er" kp="150" kv="8"/>
    <position name="l_sfe" joint="l_sfe" kp="300" kv="20"/>
    <position name="l_saa" joint="l_saa" kp="300" kv="20"/>
    <position name="l_hr" joint="l_hr" kp="150" kv="8"/>
    <position name="l_er" joint="l_er" kp="150" kv="8"/>
    <position name="waist_flex" joint="waist_flex" kp="3000" kv="150"/>
    <position name="waist_lat" joint="waist_lat" kp="3000" kv="150"/>
    <position name="waist_twist" joint="waist_twist" kp="2000" kv="100"/>
    <position name="neck_flex" joint="neck_flex" kp="150" kv="8"/>
    <position name="neck_turn" joint="neck_turn" kp="100" kv="5"/>
  </actuator>
</mujoco>
