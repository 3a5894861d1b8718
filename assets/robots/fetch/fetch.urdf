<?xml version="1.0"?>
<!--
  Fetch mobile manipulator for momart, written from the published dimensions
  (shared/reference/fetch-robot.md): joint origins, axes, limits, efforts, velocities and link
  masses are Fetch's. Geometry is primitive boxes and cylinders of about the real link sizes.

  Simplifications, each on purpose:
  - The two drive wheels and the casters are visual only. The base moves on a planar chain from
    the fixed `odom` frame (prismatic x, prismatic y, yaw), velocity-driven by momart-sim's
    `BaseController` as a differential drive. It collides with the scene like any link, cannot tip,
    and needs no wheel-contact tuning.
  - torso_fixed_link's mass (13.3 kg) is folded into base_link; its column is a base collider.
  - Frames without mass (cameras, laser, end effector tip) are massless fixed links: the loader
    folds them away and momart-sim reads their poses back from this file.
-->
<robot name="fetch">
  <material name="base_grey"><color rgba="0.62 0.64 0.66 1"/></material>
  <material name="shell_white"><color rgba="0.90 0.90 0.88 1"/></material>
  <material name="accent_blue"><color rgba="0.10 0.30 0.62 1"/></material>
  <material name="dark"><color rgba="0.16 0.16 0.18 1"/></material>

  <link name="odom">
    <inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <link name="base_x_link">
    <inertial><mass value="0.1"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>
  </link>
  <link name="base_y_link">
    <inertial><mass value="0.1"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>
  </link>
  <joint name="base_x_joint" type="prismatic">
    <parent link="odom"/>
    <child link="base_x_link"/>
    <axis xyz="1 0 0"/>
    <limit lower="-100" upper="100" effort="3000" velocity="1.5"/>
  </joint>
  <joint name="base_y_joint" type="prismatic">
    <parent link="base_x_link"/>
    <child link="base_y_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-100" upper="100" effort="3000" velocity="1.5"/>
  </joint>
  <joint name="base_yaw_joint" type="continuous">
    <parent link="base_y_link"/>
    <child link="base_link"/>
    <axis xyz="0 0 1"/>
    <limit effort="1500" velocity="4.5"/>
  </joint>

  <link name="base_link">
    <inertial>
      <origin xyz="-0.03 0 0.20"/>
      <mass value="83.3"/>
      <inertia ixx="1.9" ixy="0" ixz="0" iyy="1.9" iyz="0" izz="2.9"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.18"/>
      <geometry><cylinder radius="0.28" length="0.34"/></geometry>
      <material name="base_grey"/>
    </visual>
    <visual>
      <origin xyz="0.0012914 0.18738 0.055325" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.0605" length="0.04"/></geometry>
      <material name="dark"/>
    </visual>
    <visual>
      <origin xyz="0.0012914 -0.18738 0.055325" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.0605" length="0.04"/></geometry>
      <material name="dark"/>
    </visual>
    <visual>
      <origin xyz="-0.086875 0 0.62"/>
      <geometry><box size="0.22 0.26 0.52"/></geometry>
      <material name="shell_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.18"/>
      <geometry><cylinder radius="0.28" length="0.34"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.086875 0 0.62"/>
      <geometry><box size="0.22 0.26 0.52"/></geometry>
    </collision>
  </link>

  <link name="torso_lift_link">
    <inertial>
      <origin xyz="-0.013 0 0.31"/>
      <mass value="10.78"/>
      <inertia ixx="0.33" ixy="0" ixz="0" iyy="0.34" iyz="0" izz="0.1"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.40"/>
      <geometry><box size="0.24 0.30 0.42"/></geometry>
      <material name="shell_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.40"/>
      <geometry><box size="0.24 0.30 0.42"/></geometry>
    </collision>
  </link>
  <joint name="torso_lift_joint" type="prismatic">
    <parent link="base_link"/>
    <child link="torso_lift_link"/>
    <origin xyz="-0.086875 0 0.37743"/>
    <axis xyz="0 0 1"/>
    <limit lower="0" upper="0.38615" effort="450" velocity="0.1"/>
  </joint>

  <link name="head_pan_link">
    <inertial>
      <origin xyz="0.03 0 0.06"/>
      <mass value="2.256"/>
      <inertia ixx="0.013" ixy="0" ixz="0" iyy="0.013" iyz="0" izz="0.02"/>
    </inertial>
    <visual>
      <origin xyz="0.02 0 0.035"/>
      <geometry><box size="0.16 0.22 0.05"/></geometry>
      <material name="base_grey"/>
    </visual>
  </link>
  <joint name="head_pan_joint" type="revolute">
    <parent link="torso_lift_link"/>
    <child link="head_pan_link"/>
    <origin xyz="0.053125 0 0.603001"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.57" upper="1.57" effort="0.32" velocity="1.57"/>
  </joint>

  <link name="head_tilt_link">
    <inertial>
      <origin xyz="0.02 0 0"/>
      <mass value="0.909"/>
      <inertia ixx="0.004" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.004"/>
    </inertial>
    <visual>
      <origin xyz="0.0 0 0.02"/>
      <geometry><box size="0.09 0.24 0.07"/></geometry>
      <material name="shell_white"/>
    </visual>
  </link>
  <joint name="head_tilt_joint" type="revolute">
    <parent link="head_pan_link"/>
    <child link="head_tilt_link"/>
    <origin xyz="0.14253 0 0.057999"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.76" upper="1.45" effort="0.68" velocity="1.57"/>
  </joint>

  <link name="head_camera_link"/>
  <joint name="head_camera_joint" type="fixed">
    <parent link="head_tilt_link"/>
    <child link="head_camera_link"/>
    <origin xyz="0.055 0 0.0225"/>
  </joint>

  <link name="shoulder_pan_link">
    <inertial>
      <origin xyz="0.09 0 0.04"/>
      <mass value="2.559"/>
      <inertia ixx="0.0043" ixy="0" ixz="0" iyy="0.0087" iyz="0" izz="0.0087"/>
    </inertial>
    <visual>
      <origin xyz="0.06 0 0.03"/>
      <geometry><box size="0.17 0.11 0.12"/></geometry>
      <material name="accent_blue"/>
    </visual>
    <collision>
      <origin xyz="0.06 0 0.03"/>
      <geometry><box size="0.17 0.11 0.12"/></geometry>
    </collision>
  </link>
  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="torso_lift_link"/>
    <child link="shoulder_pan_link"/>
    <origin xyz="0.119525 0 0.34858"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.6056" upper="1.6056" effort="33.82" velocity="1.256"/>
  </joint>

  <link name="shoulder_lift_link">
    <inertial>
      <origin xyz="0.11 0 0"/>
      <mass value="2.662"/>
      <inertia ixx="0.0028" ixy="0" ixz="0" iyy="0.011" iyz="0" izz="0.011"/>
    </inertial>
    <visual>
      <origin xyz="0.11 0 0"/>
      <geometry><box size="0.22 0.10 0.10"/></geometry>
      <material name="shell_white"/>
    </visual>
    <collision>
      <origin xyz="0.11 0 0"/>
      <geometry><box size="0.22 0.10 0.10"/></geometry>
    </collision>
  </link>
  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_pan_link"/>
    <child link="shoulder_lift_link"/>
    <origin xyz="0.117 0 0.06"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.221" upper="1.518" effort="131.76" velocity="1.454"/>
  </joint>

  <link name="upperarm_roll_link">
    <inertial>
      <origin xyz="0.07 0 0"/>
      <mass value="2.331"/>
      <inertia ixx="0.0019" ixy="0" ixz="0" iyy="0.0045" iyz="0" izz="0.0045"/>
    </inertial>
    <visual>
      <origin xyz="0.066 0 0"/>
      <geometry><box size="0.133 0.09 0.09"/></geometry>
      <material name="accent_blue"/>
    </visual>
    <collision>
      <origin xyz="0.066 0 0"/>
      <geometry><box size="0.133 0.09 0.09"/></geometry>
    </collision>
  </link>
  <joint name="upperarm_roll_joint" type="continuous">
    <parent link="shoulder_lift_link"/>
    <child link="upperarm_roll_link"/>
    <origin xyz="0.219 0 0"/>
    <axis xyz="1 0 0"/>
    <limit effort="76.94" velocity="1.571"/>
  </joint>

  <link name="elbow_flex_link">
    <inertial>
      <origin xyz="0.1 0 0"/>
      <mass value="2.130"/>
      <inertia ixx="0.0024" ixy="0" ixz="0" iyy="0.0082" iyz="0" izz="0.0082"/>
    </inertial>
    <visual>
      <origin xyz="0.098 0 0"/>
      <geometry><box size="0.197 0.09 0.09"/></geometry>
      <material name="shell_white"/>
    </visual>
    <collision>
      <origin xyz="0.098 0 0"/>
      <geometry><box size="0.197 0.09 0.09"/></geometry>
    </collision>
  </link>
  <joint name="elbow_flex_joint" type="revolute">
    <parent link="upperarm_roll_link"/>
    <child link="elbow_flex_link"/>
    <origin xyz="0.133 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.251" upper="2.251" effort="66.18" velocity="1.521"/>
  </joint>

  <link name="forearm_roll_link">
    <inertial>
      <origin xyz="0.06 0 0"/>
      <mass value="1.656"/>
      <inertia ixx="0.0016" ixy="0" ixz="0" iyy="0.003" iyz="0" izz="0.003"/>
    </inertial>
    <visual>
      <origin xyz="0.062 0 0"/>
      <geometry><box size="0.1245 0.08 0.08"/></geometry>
      <material name="accent_blue"/>
    </visual>
    <collision>
      <origin xyz="0.062 0 0"/>
      <geometry><box size="0.1245 0.08 0.08"/></geometry>
    </collision>
  </link>
  <joint name="forearm_roll_joint" type="continuous">
    <parent link="elbow_flex_link"/>
    <child link="forearm_roll_link"/>
    <origin xyz="0.197 0 0"/>
    <axis xyz="1 0 0"/>
    <limit effort="29.35" velocity="1.571"/>
  </joint>

  <link name="wrist_flex_link">
    <inertial>
      <origin xyz="0.07 0 0"/>
      <mass value="1.725"/>
      <inertia ixx="0.0016" ixy="0" ixz="0" iyy="0.003" iyz="0" izz="0.003"/>
    </inertial>
    <visual>
      <origin xyz="0.069 0 0"/>
      <geometry><box size="0.1385 0.075 0.075"/></geometry>
      <material name="shell_white"/>
    </visual>
    <collision>
      <origin xyz="0.069 0 0"/>
      <geometry><box size="0.1385 0.075 0.075"/></geometry>
    </collision>
  </link>
  <joint name="wrist_flex_joint" type="revolute">
    <parent link="forearm_roll_link"/>
    <child link="wrist_flex_link"/>
    <origin xyz="0.1245 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.16" upper="2.16" effort="25.7" velocity="2.268"/>
  </joint>

  <link name="wrist_roll_link">
    <inertial>
      <origin xyz="0.05 0 0"/>
      <mass value="0.135"/>
      <inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="0.0001"/>
    </inertial>
    <visual>
      <origin xyz="0.03 0 0" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.035" length="0.06"/></geometry>
      <material name="dark"/>
    </visual>
  </link>
  <joint name="wrist_roll_joint" type="continuous">
    <parent link="wrist_flex_link"/>
    <child link="wrist_roll_link"/>
    <origin xyz="0.1385 0 0"/>
    <axis xyz="1 0 0"/>
    <limit effort="7.36" velocity="2.268"/>
  </joint>

  <link name="gripper_link">
    <inertial>
      <origin xyz="-0.09 0 0"/>
      <mass value="1.5175"/>
      <inertia ixx="0.0013" ixy="0" ixz="0" iyy="0.0019" iyz="0" izz="0.0024"/>
    </inertial>
    <visual>
      <origin xyz="-0.075 0 0"/>
      <geometry><box size="0.09 0.14 0.06"/></geometry>
      <material name="base_grey"/>
    </visual>
    <collision>
      <origin xyz="-0.075 0 0"/>
      <geometry><box size="0.09 0.14 0.06"/></geometry>
    </collision>
  </link>
  <joint name="gripper_axis" type="fixed">
    <parent link="wrist_roll_link"/>
    <child link="gripper_link"/>
    <origin xyz="0.16645 0 0"/>
  </joint>

  <link name="l_gripper_finger_link">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="0.0798"/>
      <inertia ixx="0.00002" ixy="0" ixz="0" iyy="0.00003" iyz="0" izz="0.00003"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.0094 0"/>
      <geometry><box size="0.06 0.012 0.03"/></geometry>
      <material name="dark"/>
    </visual>
    <collision>
      <origin xyz="0 -0.0094 0"/>
      <geometry><box size="0.06 0.012 0.03"/></geometry>
    </collision>
  </link>
  <joint name="l_gripper_finger_joint" type="prismatic">
    <parent link="gripper_link"/>
    <child link="l_gripper_finger_link"/>
    <origin xyz="0 0.015425 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.05" effort="60" velocity="0.05"/>
  </joint>

  <link name="r_gripper_finger_link">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="0.0798"/>
      <inertia ixx="0.00002" ixy="0" ixz="0" iyy="0.00003" iyz="0" izz="0.00003"/>
    </inertial>
    <visual>
      <origin xyz="0 0.0094 0"/>
      <geometry><box size="0.06 0.012 0.03"/></geometry>
      <material name="dark"/>
    </visual>
    <collision>
      <origin xyz="0 0.0094 0"/>
      <geometry><box size="0.06 0.012 0.03"/></geometry>
    </collision>
  </link>
  <joint name="r_gripper_finger_joint" type="prismatic">
    <parent link="gripper_link"/>
    <child link="r_gripper_finger_link"/>
    <origin xyz="0 -0.015425 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.05" effort="60" velocity="0.05"/>
  </joint>

  <link name="wrist_camera_link"/>
  <joint name="wrist_camera_joint" type="fixed">
    <parent link="gripper_link"/>
    <child link="wrist_camera_link"/>
    <origin xyz="-0.16 0 -0.1" rpy="3.14159265 -0.2 0"/>
  </joint>

  <link name="laser_link"/>
  <joint name="laser_joint" type="fixed">
    <parent link="base_link"/>
    <child link="laser_link"/>
    <origin xyz="0.235 0 0.2878" rpy="3.14159265 0 0"/>
  </joint>
</robot>
