# Camera session design: a wrist camera on the UR10e (roughly where configs/sim/ur10e-camera.yaml
# puts it) and a 9 x 6 checkerboard on the table. `kincal plan configs/plan-ur10e-camera.yaml
# --out out/plan-ur10e-camera` writes poses.csv (one joint target per image, inside the joint
# ranges, every corner in view on the nominal robot), plan.json and plan.md.
robot: {dh: ../robots/ur10e.dh.yaml}
model: dh
units: {length: mm, angle: deg}
sensor:
  type: camera
  mount: eye-in-hand
  intrinsics: {fx: 900, fy: 900, cx: 639.5, cy: 479.5, width: 1280, height: 960}
  extrinsics: {xyz: [0, 65, 45], rpy: [0, 0, 90]}
  target: {grid: [9, 6], square: 30}
  target_pose: {xyz: [800, 150, 20], rpy: [180, 0, 25]}
  images: 30
  distance: [350, 700]
  max_angle: 35
joint_range: {all: [-180, 180]}
seed: 1
