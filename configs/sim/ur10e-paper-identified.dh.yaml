# The UR10e DH parameters identified in the seed paper (Yukhimets & Gubankov 2023, table of
# identified parameters): used as the *true* robot of the shipped simulated example.
name: ur10e-identified
convention: dh
units: {length: mm, angle: deg}
joints:
  - {name: shoulder_pan_joint, theta: 0, d: 180.7, a: 0.0015, alpha: 90.0193}
  - {name: shoulder_lift_joint, theta: 0.0047, d: -0.0002, a: -612.7056, alpha: -0.0682}
  - {name: elbow_joint, theta: 0.0015, d: -0.0002, a: -571.3064, alpha: -0.2073}
  - {name: wrist_1_joint, theta: 0.0017, d: 174.1, a: -0.0756, alpha: 89.9643}
  - {name: wrist_2_joint, theta: 0.0467, d: 120.2671, a: 0.1869, alpha: -90.0688}
  - {name: wrist_3_joint, theta: -0.0253, d: 115.8641, a: 0.0356, alpha: -0.0102}
