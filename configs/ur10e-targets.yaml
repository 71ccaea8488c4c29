# A laser-tracker session with three reflectors (SMRs) on the flange, as laser-tracker practice
# measures (configs/sim/ur10e-targets.yaml made the data: the UR10e whose DH table the seed paper
# identified, 80 configurations, each reflector shot 3 times, 10 % of the sightings missing,
# 0.02 mm tracker noise). One `target` column: one tracker frame `trk.x|y|z|roll|pitch|yaw` (the
# robot base in the tracker frame, estimated: the exported base stays at the drawing) and one
# offset per reflector `trk.<target>.x|y|z` in the flange frame, all started in closed form; the
# repeated shots of one pose are averaged and their scatter is the noise the fit is compared
# with (`noise: repeats`). 20 further configurations are held out and predicted in the fitted
# tracker frame.
robot: {dh: ../robots/ur10e.dh.yaml}
model: dh
parameters:
  - {match: "*", status: identify}
measurements:
  - {name: trk, type: tracker, file: data/ur10e-targets.csv, noise: repeats}
evaluate:
  - {name: heldout, type: tracker, file: data/ur10e-targets-heldout.csv, of: trk}
solver: {method: lm, max_iterations: 100}
output: {dir: ../out/ur10e-targets}
