<?xml version="1.0"?>
<!--
  skewed7: a synthetic 7-joint arm for testing, with non-orthogonal consecutive axes
  (60 and 75 degree twists), non-zero offsets, an off-axis joint direction, a fixed mounting
  joint in the middle of the chain, a continuous last joint and a fixed tool0 frame.
-->
<robot name="skewed7">
  <link name="base_link"/>
  <joint name="j1" type="revolute">
    <parent link="base_link"/>
    <child link="link_1"/>
    <origin xyz="0 0 0.15" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="150" velocity="1.5"/>
  </joint>
  <link name="link_1"/>
  <joint name="j2" type="revolute">
    <parent link="link_1"/>
    <child link="link_2"/>
    <origin xyz="0.02 0 0.2" rpy="1.0471975511965976 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.0" upper="2.0" effort="150" velocity="1.5"/>
  </joint>
  <link name="link_2"/>
  <joint name="j3" type="revolute">
    <parent link="link_2"/>
    <child link="link_3"/>
    <origin xyz="0 -0.05 0.3" rpy="0 1.3089969389957472 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="80" velocity="2"/>
  </joint>
  <link name="link_3"/>
  <joint name="mount" type="fixed">
    <parent link="link_3"/>
    <child link="mount_link"/>
    <origin xyz="0.01 0 0.05" rpy="0 0 0.5235987755982988"/>
  </joint>
  <link name="mount_link"/>
  <joint name="j4" type="revolute">
    <parent link="mount_link"/>
    <child link="link_4"/>
    <origin xyz="0 0.03 0.25" rpy="-1.3089969389957472 0 0.2"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.5" upper="2.5" effort="80" velocity="2"/>
  </joint>
  <link name="link_4"/>
  <joint name="j5" type="revolute">
    <parent link="link_4"/>
    <child link="link_5"/>
    <origin xyz="0.04 0 0.22" rpy="0 1.0471975511965976 0"/>
    <axis xyz="0.6 0 0.8"/>
    <limit lower="-2.9" upper="2.9" effort="40" velocity="2.5"/>
  </joint>
  <link name="link_5"/>
  <joint name="j6" type="revolute">
    <parent link="link_5"/>
    <child link="link_6"/>
    <origin xyz="0 0.02 0.18" rpy="1.3089969389957472 0.1 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.0" upper="2.0" effort="40" velocity="2.5"/>
  </joint>
  <link name="link_6"/>
  <joint name="j7" type="continuous">
    <parent link="link_6"/>
    <child link="link_7"/>
    <origin xyz="0.01 0 0.1" rpy="0 -1.0471975511965976 0"/>
    <axis xyz="0 0 1"/>
  </joint>
  <link name="link_7"/>
  <joint name="tool0_joint" type="fixed">
    <parent link="link_7"/>
    <child link="tool0"/>
    <origin xyz="0 0 0.08" rpy="0 0 0.7853981633974483"/>
  </joint>
  <link name="tool0"/>
</robot>
