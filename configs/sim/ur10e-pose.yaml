# Simulated motion-capture session: the UR10e whose true DH table the seed paper identified, a
# rigid marker body on the flange tracked in 6D (position 0.05 mm, orientation 0.2 mrad per
# axis), 80 random configurations; the mocap frame 1.8 m from the base, turned 120 deg.
robot: {dh: ../../robots/ur10e.dh.yaml}
model: dh
units: {length: mm, angle: deg}
truth: {dh: ur10e-paper-identified.dh.yaml}
sensor:
  type: pose
  configurations: 80
  frame: {xyz: [-1200, 1300, 200], rpy: [0, 0, 120]}
  marker: {xyz: [0, 25, 70], rpy: [0, 0, 45]}
  noise: 0.05
  orientation_noise: 0.0114592
encoder_noise: 0
seed: 2513
