<?xml version="1.0"?>
<!--
  Universal Robots UR10e, kinematics from the nominal DH table of the seed paper
  (robots/ur10e.dh.yaml): a2 = -612.7 mm, a3 = -571.5 mm, d1 = 180.7 mm, d4 = 174.1 mm,
  d5 = 119.8 mm, d6 = 116.5 mm. Link frames follow the usual ROS layout (the joint offset d
  is placed before the joint motion); tool0 coincides with DH frame 6.
  Inertial and visual data are rough placeholders (simple shapes), not manufacturer data.
-->
<robot name="ur10e">
  <material name="grey">
    <color rgba="0.7 0.7 0.7 1.0"/>
  </material>

  <link name="base_link">
    <visual>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <geometry><cylinder radius="0.095" length="0.1"/></geometry>
      <material name="grey"/>
    </visual>
    <inertial>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.0061" ixy="0" ixz="0" iyy="0.0061" iyz="0" izz="0.0112"/>
    </inertial>
  </link>

  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0.1807" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="330.0" velocity="2.0944"/>
    <dynamics damping="0" friction="0"/>
  </joint>

  <link name="shoulder_link">
    <visual>
      <geometry><cylinder radius="0.09" length="0.18"/></geometry>
      <material name="grey"/>
    </visual>
    <inertial>
      <mass value="7.369"/>
      <inertia ixx="0.0314" ixy="0" ixz="0" iyy="0.0314" iyz="0" izz="0.0219"/>
    </inertial>
  </link>

  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="330.0" velocity="2.0944"/>
  </joint>

  <link name="upper_arm_link">
    <visual>
      <origin xyz="-0.30635 0 0.176" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.075" length="0.6127"/></geometry>
      <material name="grey"/>
    </visual>
    <inertial>
      <origin xyz="-0.30635 0 0.176" rpy="0 1.5707963267948966 0"/>
      <mass value="13.051"/>
      <inertia ixx="0.4217" ixy="0" ixz="0" iyy="0.4217" iyz="0" izz="0.0367"/>
    </inertial>
  </link>

  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="-0.6127 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="150.0" velocity="3.1416"/>
  </joint>

  <link name="forearm_link">
    <visual>
      <origin xyz="-0.28575 0 0.049" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.06" length="0.5715"/></geometry>
      <material name="grey"/>
    </visual>
    <inertial>
      <origin xyz="-0.28575 0 0.049" rpy="0 1.5707963267948966 0"/>
      <mass value="3.989"/>
      <inertia ixx="0.1111" ixy="0" ixz="0" iyy="0.1111" iyz="0" izz="0.0107"/>
    </inertial>
  </link>

  <joint name="wrist_1_joint" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <origin xyz="-0.5715 0 0.1741" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="56.0" velocity="3.1416"/>
  </joint>

  <link name="wrist_1_link">
    <inertial>
      <mass value="2.1"/>
      <inertia ixx="0.0052" ixy="0" ixz="0" iyy="0.0052" iyz="0" izz="0.0036"/>
    </inertial>
  </link>

  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <origin xyz="0 -0.1198 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="56.0" velocity="3.1416"/>
  </joint>

  <link name="wrist_2_link">
    <inertial>
      <mass value="1.98"/>
      <inertia ixx="0.0049" ixy="0" ixz="0" iyy="0.0049" iyz="0" izz="0.0034"/>
    </inertial>
  </link>

  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <origin xyz="0 0.1165 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="56.0" velocity="3.1416"/>
  </joint>

  <link name="wrist_3_link">
    <inertial>
      <origin xyz="0 0 -0.025" rpy="0 0 0"/>
      <mass value="0.615"/>
      <inertia ixx="0.0003" ixy="0" ixz="0" iyy="0.0003" iyz="0" izz="0.0005"/>
    </inertial>
  </link>

  <!-- ROS-industrial frames: flange (x out of the flange), tool0 (z out of the flange) -->
  <joint name="wrist_3_flange_joint" type="fixed">
    <parent link="wrist_3_link"/>
    <child link="flange"/>
    <origin xyz="0 0 0" rpy="0 -1.5707963267948966 -1.5707963267948966"/>
  </joint>
  <link name="flange"/>

  <joint name="flange_tool0_joint" type="fixed">
    <parent link="flange"/>
    <child link="tool0"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 1.5707963267948966"/>
  </joint>
  <link name="tool0"/>

  <transmission name="shoulder_pan_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="shoulder_pan_joint">
      <hardwareInterface>hardware_interface/PositionJointInterface</hardwareInterface>
    </joint>
    <actuator name="shoulder_pan_motor">
      <mechanicalReduction>101</mechanicalReduction>
    </actuator>
  </transmission>

  <gazebo reference="wrist_3_link">
    <selfCollide>false</selfCollide>
  </gazebo>
  <gazebo>
    <plugin name="gazebo_ros_control" filename="libgazebo_ros_control.so">
      <robotNamespace>/ur10e</robotNamespace>
    </plugin>
  </gazebo>
</robot>
