# Simulated eye-in-hand camera session: a 1280 x 960 camera with lens distortion on the flange of
# the UR10e whose true DH table the seed paper identified, photographing a 9 x 6 checkerboard
# (30 mm squares) lying on the table 0.8 m in front of the robot; 30 images from 0.35 to 0.7 m,
# the board tilted up to 35 deg, every corner in view, 0.3 px detector noise per axis.
# configs/ur10e-camera.yaml calibrates the first 24 images and checks the last 6 held out
# (configs/data/ur10e-camera*.csv were cut from this spec's data).
robot: {dh: ../../robots/ur10e.dh.yaml}
model: dh
units: {length: mm, angle: deg}
truth: {dh: ur10e-paper-identified.dh.yaml}
sensor:
  type: camera
  mount: eye-in-hand
  configurations: 30
  intrinsics: {fx: 905, fy: 902, cx: 646, cy: 478, distortion: [-0.12, 0.08, 0.0008, -0.0005, 0], width: 1280, height: 960}
  extrinsics: {xyz: [5, 65, 45], rpy: [0.5, -1, 90]}     # camera optical frame in the flange frame
  target: {grid: [9, 6], square: 30}
  target_pose: {xyz: [800, 150, 20], rpy: [180, 0, 25]}  # board in the base frame, facing up
  distance: [350, 700]
  max_angle: 35
  noise: 0.3
encoder_noise: 0
seed: 2626
