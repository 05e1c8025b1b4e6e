<!--
  Tabletop grasping scene: the Panda of panda.xml, a table whose top is the plane z = 0 (the robot base height),
  and a floor. The target object is added in code (gatac_jax.sim.scene) as a free body named "object".
  Collision bits: floor contype 8, table contype 1, hand/fingers contype 4; the object lists 1|4|8 in conaffinity.
-->
<mujoco model="panda_tabletop">
  <include file="panda.xml"/>

  <option timestep="0.005" integrator="implicitfast" iterations="6" ls_iterations="8" cone="pyramidal">
    <flag eulerdamp="disable"/>
  </option>

  <custom>
    <numeric data="12" name="max_contact_points"/>
  </custom>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <asset>
    <material name="table_wood" rgba="0.62 0.48 0.36 1"/>
    <material name="floor_grey" rgba="0.3 0.3 0.32 1"/>
  </asset>

  <worldbody>
    <light name="top" pos="0.4 0 1.5" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" pos="0 0 -0.75" material="floor_grey"
          contype="8" conaffinity="0" group="1"/>
    <geom name="table" type="box" pos="0.5 0 -0.025" size="0.5 0.6 0.025" material="table_wood"
          contype="1" conaffinity="0" group="0" friction="0.8 0.005 0.0001"/>
  </worldbody>
</mujoco>
