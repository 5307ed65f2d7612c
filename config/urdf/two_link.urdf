<?xml version="1.0"?>
<!-- The planar two-link arm of Choi, Cabrera & Hatton (section IV), written for riemannian_planner.
     Equal links: mass m = 1 kg, length l = 1 m, each a uniform slender rod (centre of mass at l/2,
     inertia m l^2 / 12 about the centre). The arm moves in the world's x-z plane: both joint axes
     are -y, so a positive angle turns the arm from +x towards +z (up), and gravity (0, 0, -9.81)
     acts in the arm's plane. q = (0, 0) is the arm stretched along +x.
     Joint viscous friction: damping 0.5 N m s/rad on both joints. -->
<robot name="two_link">
  <link name="base_link"/>
  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="100.0" velocity="10.0"/>
    <dynamics damping="0.5" friction="0.0"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0.5 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="1e-6" ixy="0" ixz="0" iyy="0.08333333333333333" iyz="0" izz="0.08333333333333333"/>
    </inertial>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="1.0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="100.0" velocity="10.0"/>
    <dynamics damping="0.5" friction="0.0"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.5 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="1e-6" ixy="0" ixz="0" iyy="0.08333333333333333" iyz="0" izz="0.08333333333333333"/>
    </inertial>
  </link>
  <joint name="tip_joint" type="fixed">
    <parent link="link2"/>
    <child link="tip"/>
    <origin xyz="1.0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="tip"/>
</robot>
