# Universal Robots UR10e, nominal standard DH table as used by the seed paper
# (Yukhimets & Gubankov 2023, see shared/paper/DIGEST.md): Rz(q+theta) Tz(d) Tx(a) Rx(alpha).
# Joint ranges: +-360 deg for every joint, as on the UR10e datasheet.
name: ur10e
convention: dh
units: {length: mm, angle: deg}
joints:
  - {name: shoulder_pan_joint,  type: revolute, theta: 0, d: 180.7, a: 0,      alpha: 90,  lower: -360, upper: 360}
  - {name: shoulder_lift_joint, type: revolute, theta: 0, d: 0,     a: -612.7, alpha: 0,   lower: -360, upper: 360}
  - {name: elbow_joint,         type: revolute, theta: 0, d: 0,     a: -571.5, alpha: 0,   lower: -360, upper: 360}
  - {name: wrist_1_joint,       type: revolute, theta: 0, d: 174.1, a: 0,      alpha: 90,  lower: -360, upper: 360}
  - {name: wrist_2_joint,       type: revolute, theta: 0, d: 119.8, a: 0,      alpha: -90, lower: -360, upper: 360}
  - {name: wrist_3_joint,       type: revolute, theta: 0, d: 116.5, a: 0,      alpha: 0,   lower: -360, upper: 360}
