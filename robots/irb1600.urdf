<?xml version="1.0"?>
<!--
  A 6-joint industrial arm with the geometry of an ABB IRB 1600-6/1.45 (shoulder offset 150 mm,
  shoulder height 486.5 mm, upper arm 475 mm, forearm 600 mm, flange 65 mm; axis limits from the
  datasheet: +-180, -63..+136, -235..+55, +-200, -115..+115, +-400 deg). Written for kincal's tests
  from published dimensions; kinematics only (no inertials, no meshes). The flange frame has z
  along the last axis.
-->
<robot name="irb1600">
  <link name="base_link"/>
  <joint name="joint_1" type="revolute">
    <parent link="base_link"/>
    <child link="link_1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141593" upper="3.141593" effort="100" velocity="2.0"/>
  </joint>
  <link name="link_1"/>
  <joint name="joint_2" type="revolute">
    <parent link="link_1"/>
    <child link="link_2"/>
    <origin xyz="0.15 0 0.4865" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.099557" upper="2.373648" effort="100" velocity="2.0"/>
  </joint>
  <link name="link_2"/>
  <joint name="joint_3" type="revolute">
    <parent link="link_2"/>
    <child link="link_3"/>
    <origin xyz="0 0 0.475" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-4.101524" upper="0.959931" effort="100" velocity="2.0"/>
  </joint>
  <link name="link_3"/>
  <joint name="joint_4" type="revolute">
    <parent link="link_3"/>
    <child link="link_4"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3.490659" upper="3.490659" effort="100" velocity="2.0"/>
  </joint>
  <link name="link_4"/>
  <joint name="joint_5" type="revolute">
    <parent link="link_4"/>
    <child link="link_5"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.007129" upper="2.007129" effort="100" velocity="2.0"/>
  </joint>
  <link name="link_5"/>
  <joint name="joint_6" type="revolute">
    <parent link="link_5"/>
    <child link="link_6"/>
    <origin xyz="0.065 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-6.981317" upper="6.981317" effort="100" velocity="2.0"/>
  </joint>
  <link name="link_6"/>
  <joint name="flange_joint" type="fixed">
    <parent link="link_6"/>
    <child link="flange"/>
    <origin xyz="0 0 0" rpy="0 1.5707963267948966 0"/>
  </joint>
  <link name="flange"/>
</robot>
