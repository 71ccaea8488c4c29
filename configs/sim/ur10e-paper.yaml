# Simulated fixed-point experiment resembling the seed paper's (Yukhimets & Gubankov 2023):
# nominal = the UR10e datasheet DH table, truth = the table the paper identified, 3 fixed
# points x 21 poses, pointing noise 0.08 mm.
robot: {dh: ../../robots/ur10e.dh.yaml}
model: dh
units: {length: mm, angle: deg}
truth: {dh: ur10e-paper-identified.dh.yaml}
tool: [2, -3, 150]
points: 3
poses_per_point: 21
orientation_spread: 60
pointing_noise: 0.08
encoder_noise: 0
seed: 2023
