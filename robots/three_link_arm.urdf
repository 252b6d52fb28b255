<?xml version="1.0"?>
<!--
  The three-link arm of Jiang, Wu & Sui (Processes 2025), Table 1, as read by aprmpc.

  This file is the single source of the arm's kinematic and inertial parameters.
  The paper's section 2.1 is degenerate if taken literally (point masses on the joint
  axes), so the toolkit reads it as uniform links with the centre of mass at mid-length:

  - joint_1: revolute about world z at the origin. link_1: solid cylinder along +z,
    length 1.5 m, radius 0.1 m, mass 5 kg, COM at z = 0.75 m.
      Ixx = Iyy = m (3 r^2 + L^2) / 12 = 0.95 kg m^2, Izz = m r^2 / 2 = 0.025 kg m^2.
  - joint_2: at (0, 0, 1.5), revolute about y. link_2: slender rod along local +x,
    length 1.75 m, mass 8 kg, COM at x = 0.875 m, Iyy = Izz = m L^2 / 12, Ixx = 0.
  - joint_3: at the end of link 2, revolute about y. link_3: slender rod along +x,
    length 1.0 m, mass 10 kg, COM at x = 0.5 m, same inertia form.
  - tool: fixed frame at the tip of link 3.

  q = 0 is the arm stretched horizontally along +x. A positive joint-2/3 angle turns the
  link about +y, i.e. lowers its tip. Gravity (9.8 m/s^2 along -z, the paper's value) is not
  a URDF field: aprmpc.load_robot("three_link") sets it.
  Limits: effort 500 N m per joint (the bound used for the peer comparison in the notes),
  velocity 3 rad/s, position +-2.8 / +-2.0 / +-2.4 rad.
-->
<robot name="three_link_arm">
  <material name="grey"><color rgba="0.6 0.6 0.65 1.0"/></material>
  <material name="blue"><color rgba="0.2 0.4 0.8 1.0"/></material>
  <material name="orange"><color rgba="0.9 0.5 0.1 1.0"/></material>
  <material name="dark"><color rgba="0.2 0.2 0.2 1.0"/></material>

  <link name="base_link">
    <visual>
      <origin xyz="0 0 -0.05" rpy="0 0 0"/>
      <geometry><box size="0.5 0.5 0.1"/></geometry>
      <material name="dark"/>
    </visual>
  </link>

  <joint name="joint_1" type="revolute">
    <parent link="base_link"/>
    <child link="link_1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8" upper="2.8" effort="500" velocity="3.0"/>
  </joint>

  <link name="link_1">
    <inertial>
      <origin xyz="0 0 0.75" rpy="0 0 0"/>
      <mass value="5.0"/>
      <inertia ixx="0.95" ixy="0" ixz="0" iyy="0.95" iyz="0" izz="0.025"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.75" rpy="0 0 0"/>
      <geometry><cylinder radius="0.1" length="1.5"/></geometry>
      <material name="grey"/>
    </visual>
  </link>

  <joint name="joint_2" type="revolute">
    <parent link="link_1"/>
    <child link="link_2"/>
    <origin xyz="0 0 1.5" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" effort="500" velocity="3.0"/>
  </joint>

  <link name="link_2">
    <inertial>
      <origin xyz="0.875 0 0" rpy="0 0 0"/>
      <mass value="8.0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="2.0416666666666665" iyz="0" izz="2.0416666666666665"/>
    </inertial>
    <visual>
      <origin xyz="0.875 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.06" length="1.75"/></geometry>
      <material name="blue"/>
    </visual>
  </link>

  <joint name="joint_3" type="revolute">
    <parent link="link_2"/>
    <child link="link_3"/>
    <origin xyz="1.75 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.4" upper="2.4" effort="500" velocity="3.0"/>
  </joint>

  <link name="link_3">
    <inertial>
      <origin xyz="0.5 0 0" rpy="0 0 0"/>
      <mass value="10.0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0.8333333333333334" iyz="0" izz="0.8333333333333334"/>
    </inertial>
    <visual>
      <origin xyz="0.5 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.05" length="1.0"/></geometry>
      <material name="orange"/>
    </visual>
  </link>

  <joint name="tool_joint" type="fixed">
    <parent link="link_3"/>
    <child link="tool"/>
    <origin xyz="1.0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="tool"/>
</robot>
