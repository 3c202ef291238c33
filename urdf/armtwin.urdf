<?xml version="1.0"?>
<!--
  armtwin: the seed's 4-joint suction handling arm (DH table a = L1..L4, alpha = pi/2, 0, 0, 0,
  d = 0). Link lengths L1 = 0.1, L2 = 0.5, L3 = 0.5, L4 = 0.1 m.

  Frames. base_link is DH frame 0: on the j1 (yaw) axis, at the height of the j2 axis, z up.
  The pedestal under it reaches the floor at z = -0.75 m. Each pitch joint turns about
  local -y, so +q raises the arm and the URDF link frames equal the DH frames rotated by
  Rx(-pi/2) (no angle offsets). tool is DH frame 4: at the suction cup's face, x out of the cup.
  Acceleration and jerk limits and named poses, which URDF cannot hold, are in armtwin.toml.
-->
<robot name="armtwin">
  <material name="pedestal"><color rgba="0.25 0.27 0.30 1"/></material>
  <material name="arm"><color rgba="0.95 0.55 0.10 1"/></material>
  <material name="joint"><color rgba="0.20 0.20 0.22 1"/></material>
  <material name="cup"><color rgba="0.10 0.35 0.80 1"/></material>
  <material name="bellows"><color rgba="0.12 0.12 0.12 1"/></material>

  <link name="base_link">
    <inertial>
      <origin xyz="0 0 -0.425" rpy="0 0 0"/>
      <mass value="25.0"/>
      <inertia ixx="0.955833" ixy="0" ixz="0" iyy="0.955833" iyz="0" izz="0.15125"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.425" rpy="0 0 0"/>
      <geometry><cylinder radius="0.11" length="0.65"/></geometry><material name="pedestal"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.425" rpy="0 0 0"/>
      <geometry><cylinder radius="0.11" length="0.65"/></geometry>
    </collision>
  </link>

  <joint name="j1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.96706" upper="2.96706" velocity="2.0" effort="80"/>
  </joint>

  <link name="link1">
    <inertial>
      <origin xyz="0.03 0 -0.05" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.0166667" ixy="0" ixz="0" iyy="0.0258667" iyz="0" izz="0.0358667"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.055" rpy="0 0 0"/>
      <geometry><cylinder radius="0.10" length="0.09"/></geometry><material name="joint"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.055" rpy="0 0 0"/>
      <geometry><cylinder radius="0.10" length="0.09"/></geometry>
    </collision>
    <visual>
      <origin xyz="0.1 0 0" rpy="0 0 0"/>
      <geometry><box size="0.12 0.16 0.08"/></geometry><material name="arm"/>
    </visual>
    <collision>
      <origin xyz="0.1 0 0" rpy="0 0 0"/>
      <geometry><box size="0.12 0.16 0.08"/></geometry>
    </collision>
  </link>

  <joint name="j2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.1 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-1.5708" upper="2.61799" velocity="1.5" effort="120"/>
  </joint>

  <link name="link2">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="2.5"/>
      <inertia ixx="0.00302083" ixy="0" ixz="0" iyy="0.0537708" iyz="0" izz="0.0534167"/>
    </inertial>
    <visual>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <geometry><box size="0.400 0.07 0.08"/></geometry><material name="arm"/>
    </visual>
    <collision>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <geometry><box size="0.400 0.07 0.08"/></geometry>
    </collision>
    <visual>
      <origin xyz="0.5 0 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.05" length="0.09"/></geometry><material name="joint"/>
    </visual>
    <collision>
      <origin xyz="0.5 0 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.05" length="0.09"/></geometry>
    </collision>
  </link>

  <joint name="j3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.61799" upper="2.61799" velocity="2.0" effort="60"/>
  </joint>

  <link name="link3">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="1.5"/>
      <inertia ixx="0.0010625" ixy="0" ixz="0" iyy="0.0318625" iyz="0" izz="0.0317"/>
    </inertial>
    <visual>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <geometry><box size="0.400 0.06 0.07"/></geometry><material name="arm"/>
    </visual>
    <collision>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <geometry><box size="0.400 0.06 0.07"/></geometry>
    </collision>
    <visual>
      <origin xyz="0.5 0 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.04" length="0.08"/></geometry><material name="joint"/>
    </visual>
    <collision>
      <origin xyz="0.5 0 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.04" length="0.08"/></geometry>
    </collision>
  </link>

  <joint name="j4" type="revolute">
    <parent link="link3"/>
    <child link="link4"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.61799" upper="2.61799" velocity="3.0" effort="15"/>
  </joint>

  <link name="link4">
    <inertial>
      <origin xyz="0.04 0 0" rpy="0 0 0"/>
      <mass value="0.4"/>
      <inertia ixx="0.000125" ixy="0" ixz="0" iyy="0.0001825" iyz="0" izz="0.0001825"/>
    </inertial>
    <visual>
      <origin xyz="0.04 0 0" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.022" length="0.06"/></geometry><material name="arm"/>
    </visual>
    <collision>
      <origin xyz="0.04 0 0" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.022" length="0.06"/></geometry>
    </collision>
  </link>

  <joint name="tool_joint" type="fixed">
    <parent link="link4"/>
    <child link="tool"/>
    <origin xyz="0.1 0 0" rpy="1.5707963267948966 0 0"/>
  </joint>

  <link name="tool">
    <!-- The tool frame's origin is the lip of the suction cup's bellows, uncompressed; x is
         the approach axis. The bellows (12 mm stroke, radius 15 mm) is soft: the emulator's
         plant models its spring and seal, so only the rigid cup holder above it collides. -->
    <inertial>
      <origin xyz="-0.02 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="3.125e-05" ixy="0" ixz="0" iyy="1.89583e-05" iyz="0" izz="1.89583e-05"/>
    </inertial>
    <visual>
      <origin xyz="-0.022 0 0" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.025" length="0.02"/></geometry><material name="cup"/>
    </visual>
    <visual>
      <origin xyz="-0.006 0 0" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.015" length="0.012"/></geometry><material name="bellows"/>
    </visual>
    <collision>
      <origin xyz="-0.022 0 0" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.025" length="0.02"/></geometry>
    </collision>
  </link>
</robot>

