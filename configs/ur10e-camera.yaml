# An eye-in-hand camera session: a wrist camera photographing a 9 x 6 checkerboard (30 mm squares)
# on the table (configs/sim/ur10e-camera.yaml made the data: the UR10e whose DH table the seed
# paper identified, a camera with lens distortion, 0.3 px detector noise). The robot's geometry,
# the camera frame in the flange frame `cam.x|y|z|roll|pitch|yaw`, the board in the base frame
# `cam.target.*` and the intrinsics `cam.fx|fy|cx|cy|k1|k2|p1|p2|k3` in one solve, residuals in
# pixels over `pixel_sigma`; the intrinsics start at a previous calibration's, rounded (one focal
# length, k1 and k2 to 0.1), the frames in closed form (homographies, hand-eye AX = XB). 24 images
# calibrate, 6 more are held out. Outputs: cam.camera_info.yaml, `cam_optical_frame` in
# calibrated.urdf, per-image reprojection in report.json / report.md and two SVGs.
robot: {dh: ../robots/ur10e.dh.yaml}
model: dh
parameters:
  - {match: "*", status: identify}
measurements:
  - name: cam
    type: camera
    file: data/ur10e-camera.csv
    mount: eye-in-hand
    target: {grid: [9, 6], square: 0.03}
    intrinsics: {fx: 900, fy: 900, cx: 645, cy: 480, distortion: [-0.1, 0.1, 0, 0, 0], width: 1280, height: 960}
    pixel_sigma: 0.3
evaluate:
  - name: heldout
    type: camera
    of: cam
    file: data/ur10e-camera-heldout.csv
    mount: eye-in-hand
    target: {grid: [9, 6], square: 0.03}
    intrinsics: {fx: 900, fy: 900, cx: 645, cy: 480, distortion: [-0.1, 0.1, 0, 0, 0], width: 1280, height: 960}
    pixel_sigma: 0.3
solver: {method: lm, max_iterations: 100}
output: {dir: ../out/ur10e-camera}
