# A motion-capture session: the 6D pose of a marker body on the flange (configs/sim/ur10e-pose.yaml
# made the data: the UR10e whose DH table the seed paper identified, 60 configurations, 0.05 mm /
# 0.2 mrad noise, quaternions). The robot base in the mocap frame `body.x|y|z|roll|pitch|yaw` and
# the body on the flange `body.marker.x|y|z|roll|pitch|yaw` are estimated with the robot,
# started in closed form (hand-eye AX = XB); position and orientation residuals each over its
# own sigma. 20 further configurations are held out.
robot: {dh: ../robots/ur10e.dh.yaml}
model: dh
parameters:
  - {match: "*", status: identify}
measurements:
  - {name: body, type: pose, file: data/ur10e-pose.csv, position_sigma: 5.0e-5, orientation_sigma: 2.0e-4}
evaluate:
  - {name: heldout, type: pose, file: data/ur10e-pose-heldout.csv, of: body}
solver: {method: lm, max_iterations: 100}
output: {dir: ../out/ur10e-pose}
