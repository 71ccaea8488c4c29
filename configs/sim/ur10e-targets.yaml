# Simulated laser-tracker session: the UR10e whose true DH table the seed paper identified,
# three reflectors (SMRs) on a plate on the flange, 100 random configurations, each reflector
# measured 3 times per configuration (repeated shots), 10 % of the sightings missing (a reflector
# turned away), 0.02 mm tracker noise per axis. The tracker stands 2.5 m from the base, turned
# 30 deg. configs/ur10e-targets.yaml calibrates the first 80 configurations and checks the last
# 20 held out (configs/data/ur10e-targets*.csv were cut from this spec's data).
robot: {dh: ../../robots/ur10e.dh.yaml}
model: dh
units: {length: mm, angle: deg}
truth: {dh: ur10e-paper-identified.dh.yaml}
sensor:
  type: tracker
  configurations: 100
  frame: {xyz: [2500, 400, -350], rpy: [0.5, -0.3, 30]}
  targets: {A: [60, 0, 40], B: [-30, 52, 40], C: [-30, -52, 40]}
  noise: 0.02
  missing: 0.1
  shots: 3
encoder_noise: 0
seed: 2512
