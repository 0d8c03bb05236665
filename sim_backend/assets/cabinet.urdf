<?xml version="1.0"?>
<!-- Drawer-Pick's cabinet: a carcass with a fixed top (it hides a closed drawer's contents
     from the top-down camera) and one drawer on a prismatic joint along +x, 0-0.11 m of
     travel. The drawer's U-handle stands 5 cm in front of its face, 10 cm between its posts:
     closed jaws come down into that gap and pull the drawer open by pushing the bar away.
     Base origin: the centre of the carcass footprint on the table. Loaded with a fixed
     base; joint friction and damping are set by sim_backend.drawer. -->
<robot name="cabinet">
  <material name="wood"><color rgba="0.55 0.42 0.3 1"/></material>
  <material name="drawer"><color rgba="0.7 0.62 0.5 1"/></material>
  <material name="steel"><color rgba="0.35 0.37 0.4 1"/></material>
  <link name="carcass">
    <inertial><origin xyz="0 0 0.03"/><mass value="5"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <!-- top, back, two sides (the table is its floor) -->
    <visual><origin xyz="0 0 0.056"/><geometry><box size="0.12 0.16 0.008"/></geometry><material name="wood"/></visual>
    <collision><origin xyz="0 0 0.056"/><geometry><box size="0.12 0.16 0.008"/></geometry></collision>
    <visual><origin xyz="-0.056 0 0.026"/><geometry><box size="0.008 0.16 0.052"/></geometry><material name="wood"/></visual>
    <collision><origin xyz="-0.056 0 0.026"/><geometry><box size="0.008 0.16 0.052"/></geometry></collision>
    <visual><origin xyz="0 0.076 0.026"/><geometry><box size="0.12 0.008 0.052"/></geometry><material name="wood"/></visual>
    <collision><origin xyz="0 0.076 0.026"/><geometry><box size="0.12 0.008 0.052"/></geometry></collision>
    <visual><origin xyz="0 -0.076 0.026"/><geometry><box size="0.12 0.008 0.052"/></geometry><material name="wood"/></visual>
    <collision><origin xyz="0 -0.076 0.026"/><geometry><box size="0.12 0.008 0.052"/></geometry></collision>
  </link>
  <link name="drawer">
    <inertial><origin xyz="0.01 0 0.02"/><mass value="0.3"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>
    <!-- floor (its top 1.2 cm above the table), front panel, back and side walls -->
    <visual><origin xyz="0.001 0 0.010"/><geometry><box size="0.102 0.14 0.004"/></geometry><material name="drawer"/></visual>
    <collision><origin xyz="0.001 0 0.010"/><geometry><box size="0.102 0.14 0.004"/></geometry></collision>
    <visual><origin xyz="0.056 0 0.027"/><geometry><box size="0.008 0.14 0.046"/></geometry><material name="drawer"/></visual>
    <collision><origin xyz="0.056 0 0.027"/><geometry><box size="0.008 0.14 0.046"/></geometry></collision>
    <visual><origin xyz="-0.047 0 0.0285"/><geometry><box size="0.006 0.14 0.033"/></geometry><material name="drawer"/></visual>
    <collision><origin xyz="-0.047 0 0.0285"/><geometry><box size="0.006 0.14 0.033"/></geometry></collision>
    <visual><origin xyz="0.001 0.067 0.0285"/><geometry><box size="0.102 0.006 0.033"/></geometry><material name="drawer"/></visual>
    <collision><origin xyz="0.001 0.067 0.0285"/><geometry><box size="0.102 0.006 0.033"/></geometry></collision>
    <visual><origin xyz="0.001 -0.067 0.0285"/><geometry><box size="0.102 0.006 0.033"/></geometry><material name="drawer"/></visual>
    <collision><origin xyz="0.001 -0.067 0.0285"/><geometry><box size="0.102 0.006 0.033"/></geometry></collision>
    <!-- the U-handle: two posts and the bar -->
    <visual><origin xyz="0.085 0.055 0.039"/><geometry><box size="0.05 0.01 0.012"/></geometry><material name="steel"/></visual>
    <collision><origin xyz="0.085 0.055 0.039"/><geometry><box size="0.05 0.01 0.012"/></geometry></collision>
    <visual><origin xyz="0.085 -0.055 0.039"/><geometry><box size="0.05 0.01 0.012"/></geometry><material name="steel"/></visual>
    <collision><origin xyz="0.085 -0.055 0.039"/><geometry><box size="0.05 0.01 0.012"/></geometry></collision>
    <visual><origin xyz="0.115 0 0.035"/><geometry><box size="0.01 0.12 0.02"/></geometry><material name="steel"/></visual>
    <collision><origin xyz="0.115 0 0.035"/><geometry><box size="0.01 0.12 0.02"/></geometry></collision>
  </link>
  <joint name="slide" type="prismatic">
    <parent link="carcass"/><child link="drawer"/>
    <origin xyz="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="0.11" effort="100" velocity="1.0"/>
  </joint>
</robot>
