<?xml version="1.0"?>
<!--
  The two-link arm of He, David, Yin, Sun (IEEE TSMC 2016), Section IV.
  Point masses m1 = m2 = 1 kg at the link ends, l1 = 0.8 m, l2 = 0.7 m.
  The arm moves in the vertical x-z plane; both joints turn about -y, so q = 0 is the
  horizontal pose and a positive angle lifts the link (angles from the horizontal).
  Gravity is Pinocchio's default (0, 0, -9.81).  Visuals: cylinders for the links,
  spheres for the masses; they carry no inertia.
-->
<robot name="paper_2dof">
  <material name="base_grey"><color rgba="0.35 0.35 0.38 1"/></material>
  <material name="link_blue"><color rgba="0.20 0.45 0.80 1"/></material>
  <material name="mass_orange"><color rgba="0.95 0.55 0.15 1"/></material>

  <link name="base">
    <visual>
      <origin xyz="0 0 -0.05"/>
      <geometry><box size="0.16 0.16 0.10"/></geometry>
      <material name="base_grey"/>
    </visual>
  </link>

  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-3.14159" upper="3.14159" effort="500" velocity="10"/>
  </joint>

  <link name="link1">
    <inertial>
      <origin xyz="0.8 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
    <visual>
      <origin xyz="0.4 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.025" length="0.8"/></geometry>
      <material name="link_blue"/>
    </visual>
    <visual>
      <origin xyz="0.8 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
      <material name="mass_orange"/>
    </visual>
  </link>

  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.8 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-3.14159" upper="3.14159" effort="500" velocity="10"/>
  </joint>

  <link name="link2">
    <inertial>
      <origin xyz="0.7 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
    <visual>
      <origin xyz="0.35 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.02" length="0.7"/></geometry>
      <material name="link_blue"/>
    </visual>
    <visual>
      <origin xyz="0.7 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
      <material name="mass_orange"/>
    </visual>
  </link>
</robot>
