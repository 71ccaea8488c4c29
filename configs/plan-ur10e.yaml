# Experiment design for the seed paper's set-up: a UR10e with a 150 mm probe on 3 fixed points.
# `kincal plan configs/plan-ur10e.yaml --out out/plan-ur10e` writes poses.csv (nominal-model
# joint targets within the joint limits, loadable as a probe-point data file), plan.json/plan.md and
# plan-std.svg. Optional: `joint_range: {all: [-180, 180]}` (deg), `ik_branches: 1..8` (default 4).
robot: {dh: ../robots/ur10e.dh.yaml}
model: dh
units: {length: mm, angle: deg}
tool: {xyz: [0, 0, 150]}
points: [[700, -200, 0], [700, 200, 0], [500, 0, 100]]
poses_per_point: 12
approach: {axis: [0, 0, -1], cone: 45}
noise: 0.08
keep_out: {z_min: -50}
seed: 1
