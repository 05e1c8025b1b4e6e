<!--
  Franka Emika Panda (7-DoF arm + parallel gripper), hand-authored from primitives for MJX.
  Every number's source is listed in README.md beside this file. Units: metres, kilograms, radians.
  Geom groups: 0 = geometry the wrist camera sees (arm, hand, fingers). Collision bits:
    contype 4 / conaffinity 1 on the hand and fingers (they touch the table, bit 1, and the object, which lists bit 4);
    the arm links only occlude rays (contype = conaffinity = 0), as in menagerie's MJX Panda.
-->
<mujoco model="panda">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="panda">
      <joint armature="0.1" damping="1"/>
      <geom type="capsule" contype="0" conaffinity="0" group="0" material="panda_white" density="0"/>
      <position kp="4500" kv="94" forcerange="-250 250"/>
      <default class="panda_distal">
        <joint armature="0.05" damping="0.5"/>
        <position kp="2000" kv="24" forcerange="-250 250"/>
      </default>
      <default class="panda_hand_collision">
        <geom contype="4" conaffinity="1" condim="3" friction="1 0.005 0.0001"
              solref="0.01 1" solimp="0.95 0.99 0.001" material="panda_black"/>
      </default>
      <default class="panda_finger">
        <joint type="slide" axis="0 1 0" range="0 0.04" armature="0.5" damping="2"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="panda_white" rgba="0.95 0.95 0.95 1"/>
    <material name="panda_black" rgba="0.15 0.15 0.15 1"/>
  </asset>

  <worldbody>
    <body name="link0" childclass="panda">
      <inertial mass="0.629769" pos="-0.041018 -0.00014 0.049974"
                fullinertia="0.00315 0.00388 0.004285 8.2904e-7 0.00015 8.2299e-6"/>
      <geom name="link0_c0" fromto="-0.09 0 0.06 -0.06 0 0.06" size="0.06"/>
      <body name="link1" pos="0 0 0.333" gravcomp="1">
        <inertial mass="4.970684" pos="0.003875 0.002081 -0.04762"
                  fullinertia="0.70337 0.70661 0.009117 -0.000139 0.006772 0.019169"/>
        <joint name="joint1" axis="0 0 1" range="-2.8973 2.8973"/>
        <geom name="link1_c0" fromto="0 0 -0.333 0 0 -0.05" size="0.06"/>
        <body name="link2" quat="1 -1 0 0" gravcomp="1">
          <inertial mass="0.646926" pos="-0.003141 -0.02872 0.003495"
                    fullinertia="0.007962 0.02811 0.025995 -0.003925 0.010254 0.000704"/>
          <joint name="joint2" axis="0 0 1" range="-1.7628 1.7628"/>
          <geom name="link2_c0" fromto="0 0 -0.06 0 0 0.06" size="0.06"/>
          <body name="link3" pos="0 -0.316 0" quat="1 1 0 0" gravcomp="1">
            <inertial mass="3.228604" pos="0.027518 0.039252 -0.066502"
                      fullinertia="0.037242 0.036155 0.01083 -0.004761 -0.011396 -0.012805"/>
            <joint name="joint3" axis="0 0 1" range="-2.8973 2.8973"/>
            <geom name="link3_c0" fromto="0 0 -0.22 0 0 -0.07" size="0.06"/>
            <body name="link4" pos="0.0825 0 0" quat="1 1 0 0" gravcomp="1">
              <inertial mass="3.587895" pos="-0.05317 0.104419 0.027454"
                        fullinertia="0.025853 0.019552 0.028323 0.007796 -0.001332 0.008641"/>
              <joint name="joint4" axis="0 0 1" range="-3.0718 -0.0698"/>
              <geom name="link4_c0" fromto="0 0 -0.06 0 0 0.06" size="0.06"/>
              <body name="link5" pos="-0.0825 0.384 0" quat="1 -1 0 0" gravcomp="1">
                <inertial mass="1.225946" pos="-0.011953 0.041065 -0.038437"
                          fullinertia="0.035549 0.029474 0.008627 -0.002117 -0.004037 0.000229"/>
                <joint name="joint5" axis="0 0 1" range="-2.8973 2.8973" class="panda_distal"/>
                <geom name="link5_c0" fromto="0 0 -0.31 0 0 -0.21" size="0.06"/>
                <geom name="link5_c1" fromto="0 0.08 -0.20 0 0.08 -0.06" size="0.025"/>
                <body name="link6" quat="1 1 0 0" gravcomp="1">
                  <inertial mass="1.666555" pos="0.060149 -0.014117 -0.010517"
                            fullinertia="0.001964 0.004354 0.005433 0.000109 -0.001158 0.000341"/>
                  <joint name="joint6" axis="0 0 1" range="-0.0175 3.7525" class="panda_distal"/>
                  <geom name="link6_c0" fromto="0 0 -0.07 0 0 0.01" size="0.05"/>
                  <body name="link7" pos="0.088 0 0" quat="1 1 0 0" gravcomp="1">
                    <inertial mass="0.735522" pos="0.010517 -0.004252 0.061597"
                              fullinertia="0.012516 0.010027 0.004815 -0.000428 -0.001196 -0.000741"/>
                    <joint name="joint7" axis="0 0 1" range="-2.8973 2.8973" class="panda_distal"/>
                    <geom name="link7_c0" fromto="0 0 -0.06 0 0 0.08" size="0.04"/>
                    <!-- hand = flange (0.107 along link7 z) rotated -pi/4 about z -->
                    <body name="hand" pos="0 0 0.107" quat="0.9238795 0 0 -0.3826834" gravcomp="1">
                      <inertial mass="0.73" pos="-0.01 0 0.03" diaginertia="0.001 0.0025 0.0017"/>
                      <geom name="hand_c0" class="panda_hand_collision" size="0.04 0.06" pos="0 0 0.03" quat="1 1 0 0"/>
                      <site name="tcp" pos="0 0 0.1034" size="0.005" rgba="1 0 0 1" group="3"/>
                      <camera name="wrist" pos="0.036 0 0.036" xyaxes="0 1 0 1 0 0" fovy="90"/>
                      <body name="left_finger" pos="0 0 0.0584" gravcomp="1">
                        <inertial mass="0.015" pos="0 0 0" diaginertia="2.375e-6 2.375e-6 7.5e-7"/>
                        <joint name="finger_joint1" class="panda_finger"/>
                        <geom name="left_finger_body" class="panda_hand_collision" type="box"
                              pos="0 0.0145 0.018" size="0.0105 0.007 0.018"/>
                        <geom name="left_finger_pad" class="panda_hand_collision" type="box"
                              pos="0 0.0076 0.045" size="0.00875 0.0076 0.0095"/>
                      </body>
                      <body name="right_finger" pos="0 0 0.0584" quat="0 0 0 1" gravcomp="1">
                        <inertial mass="0.015" pos="0 0 0" diaginertia="2.375e-6 2.375e-6 7.5e-7"/>
                        <joint name="finger_joint2" class="panda_finger"/>
                        <geom name="right_finger_body" class="panda_hand_collision" type="box"
                              pos="0 0.0145 0.018" size="0.0105 0.007 0.018"/>
                        <geom name="right_finger_pad" class="panda_hand_collision" type="box"
                              pos="0 0.0076 0.045" size="0.00875 0.0076 0.0095"/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <tendon>
    <!-- gripper opening / 2: the actuator drives the mean finger position, both fingers feel its force -->
    <fixed name="gripper">
      <joint joint="finger_joint1" coef="0.5"/>
      <joint joint="finger_joint2" coef="0.5"/>
    </fixed>
  </tendon>

  <equality>
    <joint joint1="finger_joint1" joint2="finger_joint2" solimp="0.95 0.99 0.001" solref="0.005 1"/>
  </equality>

  <actuator>
    <position name="actuator1" class="panda" joint="joint1" ctrlrange="-2.8973 2.8973"/>
    <position name="actuator2" class="panda" joint="joint2" ctrlrange="-1.7628 1.7628"/>
    <position name="actuator3" class="panda" joint="joint3" ctrlrange="-2.8973 2.8973" kp="3500" kv="83"/>
    <position name="actuator4" class="panda" joint="joint4" ctrlrange="-3.0718 -0.0698" kp="3500" kv="83"/>
    <position name="actuator5" class="panda_distal" joint="joint5" ctrlrange="-2.8973 2.8973"/>
    <position name="actuator6" class="panda_distal" joint="joint6" ctrlrange="-0.0175 3.7525"/>
    <position name="actuator7" class="panda_distal" joint="joint7" ctrlrange="-2.8973 2.8973"/>
    <position name="gripper" class="panda" tendon="gripper" ctrlrange="0 0.04" kp="2000" kv="40" forcerange="-140 140"/>
  </actuator>
</mujoco>
