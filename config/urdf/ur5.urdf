<?xml version="1.0"?>
<!-- Universal Robots UR5, written for riemannian_planner from the published parameters
     (Kebria et al., 2016; the values of Universal Robots' ur_description package):
     DH lengths d1 = 0.089159, a2 = 0.425, a3 = 0.39225, d4 = 0.10915, d5 = 0.09465, d6 = 0.0823 m,
     shoulder offset 0.13585 m, elbow offset 0.1197 m; link masses 3.7, 8.393, 2.275, 1.219, 1.219,
     0.1879 kg. Joint names are Universal Robots' standard ones. Joint viscous friction (not in the
     published data; chosen for this project): 2.0 N m s/rad on the three large joints, 0.5 on the
     wrists. No meshes: the figures draw the links as segments; the collision geometry is one
     cylinder per link around example-robot-data's UR5 collision meshes (its SRDF:
     config/srdf/ur5.srdf). -->
<robot name="ur5">
  <link name="base_link">
    <!-- collision: a cylinder around example-robot-data's UR5 collision mesh of this link -->
    <collision>
      <origin xyz="0 0 0.009" rpy="0 0 0"/>
      <geometry><cylinder radius="0.075" length="0.03"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.00443333156" ixy="0" ixz="0" iyy="0.00443333156" iyz="0" izz="0.0072"/>
    </inertial>
  </link>
  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0.089159" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150.0" velocity="3.15"/>
    <dynamics damping="2.0" friction="0.0"/>
  </joint>
  <link name="shoulder_link">
    <!-- collision: a cylinder around example-robot-data's UR5 collision mesh of this link -->
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.065" length="0.135"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="3.7"/>
      <inertia ixx="0.010267495893" ixy="0" ixz="0" iyy="0.010267495893" iyz="0" izz="0.00666"/>
    </inertial>
  </link>
  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0.13585 0" rpy="0 1.5707963267948966 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150.0" velocity="3.15"/>
    <dynamics damping="2.0" friction="0.0"/>
  </joint>
  <link name="upper_arm_link">
    <!-- collision: a cylinder around example-robot-data's UR5 collision mesh of this link -->
    <collision>
      <origin xyz="0 0 0.2125" rpy="0 0 0"/>
      <geometry><cylinder radius="0.065" length="0.545"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.28" rpy="0 0 0"/>
      <mass value="8.393"/>
      <inertia ixx="0.22689067591" ixy="0" ixz="0" iyy="0.22689067591" iyz="0" izz="0.0151074"/>
    </inertial>
  </link>
  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="0 -0.1197 0.425" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="150.0" velocity="3.15"/>
    <dynamics damping="2.0" friction="0.0"/>
  </joint>
  <link name="forearm_link">
    <!-- collision: a cylinder around example-robot-data's UR5 collision mesh of this link -->
    <collision>
      <origin xyz="0 0 0.1865" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.49"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.25" rpy="0 0 0"/>
      <mass value="2.275"/>
      <inertia ixx="0.049443313556" ixy="0" ixz="0" iyy="0.049443313556" iyz="0" izz="0.004095"/>
    </inertial>
  </link>
  <joint name="wrist_1_joint" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <origin xyz="0 0 0.39225" rpy="0 1.5707963267948966 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28.0" velocity="3.2"/>
    <dynamics damping="0.5" friction="0.0"/>
  </joint>
  <link name="wrist_1_link">
    <!-- collision: a cylinder around example-robot-data's UR5 collision mesh of this link -->
    <collision>
      <origin xyz="0 0.09 -0.005" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.045" length="0.09"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.219"/>
      <inertia ixx="0.111172755531" ixy="0" ixz="0" iyy="0.111172755531" iyz="0" izz="0.21942"/>
    </inertial>
  </link>
  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <origin xyz="0 0.093 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28.0" velocity="3.2"/>
    <dynamics damping="0.5" friction="0.0"/>
  </joint>
  <link name="wrist_2_link">
    <!-- collision: a cylinder around example-robot-data's UR5 collision mesh of this link -->
    <collision>
      <origin xyz="0 -0.005 0.091" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.085"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.219"/>
      <inertia ixx="0.111172755531" ixy="0" ixz="0" iyy="0.111172755531" iyz="0" izz="0.21942"/>
    </inertial>
  </link>
  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <origin xyz="0 0 0.09465" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28.0" velocity="3.2"/>
    <dynamics damping="0.5" friction="0.0"/>
  </joint>
  <link name="wrist_3_link">
    <!-- collision: a cylinder around example-robot-data's UR5 collision mesh of this link -->
    <collision>
      <origin xyz="0 0.065 0.0025" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.04" length="0.036"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.1879"/>
      <inertia ixx="0.0171364731454" ixy="0" ixz="0" iyy="0.0171364731454" iyz="0" izz="0.033822"/>
    </inertial>
  </link>
  <joint name="ee_fixed_joint" type="fixed">
    <parent link="wrist_3_link"/>
    <child link="tool0"/>
    <origin xyz="0 0.0823 0" rpy="0 0 1.5707963267948966"/>
  </joint>
  <link name="tool0"/>
</robot>
