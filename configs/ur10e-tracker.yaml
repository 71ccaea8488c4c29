# A laser-tracker calibration: the shipped validation data (data/ur10e-validation.csv: 30 poses
# of the example's true robot, the probe tip measured by a simulated tracker in its own frame,
# 0.02 mm noise, mm) fitted with the `tracker` measurement: the DH table, the TCP and the pose
# of the robot base in the tracker frame (`tracker.x|y|z|roll|pitch|yaw`, started in closed
# form). Tracker data measure lengths, so the scale is identified.
robot: {dh: ../robots/ur10e.dh.yaml}
model: dh
units: {length: mm, angle: deg}
tool: {xyz: [0, 0, 150]}
parameters:
  - {match: "*", status: identify}
measurements:
  - {name: tracker, type: tracker, file: data/ur10e-validation.csv, length_unit: mm}
solver: {method: lm, max_iterations: 100}
output: {dir: ../out/ur10e-tracker}
