<?xml version="1.0"?>
<!-- A floating parallel-jaw gripper with the Robotiq 2F-140's stroke (0-140 mm).
     Each finger slides 0-70 mm on a prismatic joint; the simulator couples them with a gear
     constraint (PyBullet ignores URDF mimic joints). The base origin is the palm centre;
     the fingertips (the TCP) lie 0.075 m below it. -->
<robot name="jaw_gripper">
  <link name="palm">
    <inertial><origin xyz="0 0 0"/><mass value="0.8"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.002"/></inertial>
    <visual><geometry><box size="0.05 0.17 0.03"/></geometry>
      <material name="grey"><color rgba="0.3 0.3 0.32 1"/></material></visual>
    <collision><geometry><box size="0.05 0.17 0.03"/></geometry></collision>
  </link>
  <link name="finger_left">
    <inertial><origin xyz="0 0.006 -0.045"/><mass value="0.05"/>
      <inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial>
    <visual><origin xyz="0 0.006 -0.045"/><geometry><box size="0.022 0.012 0.06"/></geometry>
      <material name="dark"><color rgba="0.1 0.1 0.1 1"/></material></visual>
    <collision><origin xyz="0 0.006 -0.045"/><geometry><box size="0.022 0.012 0.06"/></geometry></collision>
  </link>
  <link name="finger_right">
    <inertial><origin xyz="0 -0.006 -0.045"/><mass value="0.05"/>
      <inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial>
    <visual><origin xyz="0 -0.006 -0.045"/><geometry><box size="0.022 0.012 0.06"/></geometry>
      <material name="dark"><color rgba="0.1 0.1 0.1 1"/></material></visual>
    <collision><origin xyz="0 -0.006 -0.045"/><geometry><box size="0.022 0.012 0.06"/></geometry></collision>
  </link>
  <joint name="left" type="prismatic">
    <parent link="palm"/><child link="finger_left"/>
    <origin xyz="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="0" upper="0.07" effort="100" velocity="0.3"/>
  </joint>
  <joint name="right" type="prismatic">
    <parent link="palm"/><child link="finger_right"/>
    <origin xyz="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.07" effort="100" velocity="0.3"/>
  </joint>
</robot>
