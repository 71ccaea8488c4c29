# Experiment design for a laser tracker watching three reflectors on a UR10e's flange:
# `kincal plan configs/plan-ur10e-targets.yaml --out out/plan-targets` writes poses.csv (joint
# targets within the joint limits, one column per reflector: 1 where it is expected visible),
# plan.json and plan.md. A reflector is seen when its normal points at the tracker within `cone`.
robot: {dh: ../robots/ur10e.dh.yaml}
model: dh
units: {length: mm, angle: deg}
sensor:
  type: tracker
  frame: {xyz: [2500, 400, -350], rpy: [0.5, -0.3, 30]}   # robot base in the tracker frame
  targets: {A: [60, 0, 40], B: [-30, 52, 40], C: [-30, -52, 40]}   # tip frame
  normals: {A: [0.3, 0, 1], B: [-0.15, 0.26, 1], C: [-0.15, -0.26, 1]}   # default: tip z axis
  cone: 60
  min_targets: 3
poses: 60
noise: 0.02
seed: 1
