<?xml version="1.0"?>
<!--
  humanoid9: a made-up 9-joint humanoid torso + right arm (not a vendor's robot), the shape of
  the humanoid case of issue 27 (docs/model-selection.md, "The humanoid case"; tests/humanoid.rs).

  A 3-joint torso (yaw, pitch, roll) carries a chest plate and a shoulder mount, then a 6-joint
  arm (shoulder pitch, roll, yaw; elbow; wrist yaw, pitch) ending in a hand with a motion-capture
  marker. Dimensions are those of an adult-sized humanoid (torso 0.35 m, upper arm 0.26 m,
  forearm 0.22 m, hand 0.1 m); the limits are plausible, not measured. On purpose for the
  calibration: consecutive fixed joints (torso_roll -> chest -> shoulder mount -> shoulder;
  elbow -> forearm; wrist -> hand -> marker), rotated origins (a 15 deg tilted shoulder mount,
  a canted upper arm and wrist), and axes along x, y and z.
-->
<robot name="humanoid9">
  <link name="pelvis"/>
  <joint name="torso_yaw" type="revolute">
    <parent link="pelvis"/>
    <child link="torso_yaw_link"/>
    <origin xyz="0 0 0.12" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.8" upper="0.8" effort="150" velocity="1.5"/>
  </joint>
  <link name="torso_yaw_link"/>
  <joint name="torso_pitch" type="revolute">
    <parent link="torso_yaw_link"/>
    <child link="torso_pitch_link"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.3" upper="0.7" effort="150" velocity="1.5"/>
  </joint>
  <link name="torso_pitch_link"/>
  <joint name="torso_roll" type="revolute">
    <parent link="torso_pitch_link"/>
    <child link="torso_roll_link"/>
    <origin xyz="0.01 0 0.04" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.4" upper="0.4" effort="150" velocity="1.5"/>
  </joint>
  <link name="torso_roll_link"/>
  <!-- two fixed joints in a row: the torso frame to the chest plate, the chest to the shoulder mount -->
  <joint name="chest_fixed" type="fixed">
    <parent link="torso_roll_link"/>
    <child link="chest"/>
    <origin xyz="0.02 0 0.35" rpy="0 0.05 0"/>
  </joint>
  <link name="chest"/>
  <joint name="shoulder_mount_fixed" type="fixed">
    <parent link="chest"/>
    <child link="shoulder_mount"/>
    <origin xyz="0 -0.19 0.02" rpy="-0.2618 0 0"/>
  </joint>
  <link name="shoulder_mount"/>
  <joint name="shoulder_pitch" type="revolute">
    <parent link="shoulder_mount"/>
    <child link="shoulder_pitch_link"/>
    <origin xyz="0 -0.04 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="1.2" effort="60" velocity="2.5"/>
  </joint>
  <link name="shoulder_pitch_link"/>
  <joint name="shoulder_roll" type="revolute">
    <parent link="shoulder_pitch_link"/>
    <child link="shoulder_roll_link"/>
    <origin xyz="0 -0.05 0" rpy="0.2618 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1.6" upper="0.3" effort="60" velocity="2.5"/>
  </joint>
  <link name="shoulder_roll_link"/>
  <joint name="shoulder_yaw" type="revolute">
    <parent link="shoulder_roll_link"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 -0.11" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.5" upper="1.5" effort="40" velocity="2.5"/>
  </joint>
  <link name="upper_arm"/>
  <joint name="elbow" type="revolute">
    <parent link="upper_arm"/>
    <child link="elbow_link"/>
    <origin xyz="0.015 0 -0.15" rpy="0 0 0.1"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.2" upper="0" effort="40" velocity="2.5"/>
  </joint>
  <link name="elbow_link"/>
  <!-- a fixed joint between two movable ones: the elbow housing to the forearm -->
  <joint name="forearm_fixed" type="fixed">
    <parent link="elbow_link"/>
    <child link="forearm"/>
    <origin xyz="-0.015 0 -0.08" rpy="0 0 0"/>
  </joint>
  <link name="forearm"/>
  <joint name="wrist_yaw" type="revolute">
    <parent link="forearm"/>
    <child link="wrist_yaw_link"/>
    <origin xyz="0 0 -0.14" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.8" upper="1.8" effort="15" velocity="3"/>
  </joint>
  <link name="wrist_yaw_link"/>
  <joint name="wrist_pitch" type="revolute">
    <parent link="wrist_yaw_link"/>
    <child link="wrist_pitch_link"/>
    <origin xyz="0 0 -0.02" rpy="0 0 -0.35"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.2" upper="1.2" effort="15" velocity="3"/>
  </joint>
  <link name="wrist_pitch_link"/>
  <!-- two fixed joints at the tip: the wrist to the hand, the hand to the mocap marker -->
  <joint name="hand_fixed" type="fixed">
    <parent link="wrist_pitch_link"/>
    <child link="hand"/>
    <origin xyz="0 0 -0.06" rpy="0 0.3 0"/>
  </joint>
  <link name="hand"/>
  <joint name="marker_fixed" type="fixed">
    <parent link="hand"/>
    <child link="marker"/>
    <origin xyz="0.03 -0.02 -0.05" rpy="0 0 0"/>
  </joint>
  <link name="marker"/>
</robot>
