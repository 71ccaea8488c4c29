# Simulated eye-to-hand camera session on a 7-joint arm: a camera fixed in the cell 1.2 m in front
# of a KUKA iiwa 14 (looking back at it, tilted 22 deg down) watches a 9 x 6 checkerboard
# (20 mm squares) held on the flange, facing the camera; the geometry perturbed (0.5 mm, 0.05 deg per
# parameter), 40 images from 0.4 to 0.7 m, 0.3 px detector noise per axis.
robot: {urdf: ../../robots/iiwa14.urdf, base: base_link, tip: flange}
model: full
units: {length: mm, angle: deg}
truth: {length: 0.5, angle: 0.05}
sensor:
  type: camera
  mount: eye-to-hand
  configurations: 40
  intrinsics: {fx: 1210, fy: 1208, cx: 1022, cy: 771, distortion: [-0.08, 0.05, -0.0006, 0.0004, 0], width: 2048, height: 1536}
  extrinsics: {xyz: [1200, 0, 750], rpy: [-111.8, 0, 90]}   # camera optical frame in the base frame
  target: {grid: [9, 6], square: 20}
  target_pose: {xyz: [-80, 50, 30], rpy: [180, 0, 0]}      # board in the flange frame, facing out
  distance: [400, 700]
  max_angle: 35
  noise: 0.3
encoder_noise: 0
seed: 2627
