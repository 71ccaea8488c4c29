<?xml version="1.0"?>
<!-- A SCARA-like arm with a prismatic quill; same kinematics as robots/prismatic.dh.yaml. -->
<robot name="prismatic_scara">
  <link name="base_link"/>
  <joint name="joint_1" type="revolute">
    <parent link="base_link"/>
    <child link="link_1"/>
    <origin xyz="0 0 0.4" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.2689280275926285" upper="2.2689280275926285" effort="100" velocity="3"/>
  </joint>
  <link name="link_1"/>
  <joint name="joint_2" type="revolute">
    <parent link="link_1"/>
    <child link="link_2"/>
    <origin xyz="0.325 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.530727415391778" upper="2.530727415391778" effort="100" velocity="3"/>
  </joint>
  <link name="link_2"/>
  <!-- the quill points down: rotated by 180 degrees about x -->
  <joint name="joint_3" type="prismatic">
    <parent link="link_2"/>
    <child link="quill"/>
    <origin xyz="0.225 0 -0.02" rpy="3.141592653589793 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0" upper="0.15" effort="500" velocity="1"/>
  </joint>
  <link name="quill"/>
  <joint name="joint_4" type="revolute">
    <parent link="quill"/>
    <child link="link_4"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="20" velocity="6"/>
  </joint>
  <link name="link_4"/>
  <joint name="flange_joint" type="fixed">
    <parent link="link_4"/>
    <child link="flange"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="flange"/>
</robot>
