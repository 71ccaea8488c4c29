# Real data: a Franka Emika Panda ("panda_1") of the MUKCa project (platonics-delft,
# kinematics_calibration, MIT licence): a ball on the flange placed in two spherical sockets
# of a 3D-printed tool, 0.050 m apart, in many orientations. No external metrology.
# Needs ../shared/data (beside the project); calibrates on the `front` placement.
robot: {urdf: ../../shared/data/mukca/urdf/panda.urdf, base: panda_link0, tip: ball_link}
model: full
tool: {xyz: [0, 0, 0]}            # the ball centre is the tip link origin; its offset is estimated
parameters:
  - {match: "*", status: identify}
measurements:
  - name: front
    type: probe-point
    series:
      - {name: hole_0, file: ../../shared/data/mukca/panda_1/front/hole_0.csv}
      - {name: hole_1, file: ../../shared/data/mukca/panda_1/front/hole_1.csv}
  - {name: front_bar, type: distance, between: [front/hole_0, front/hole_1], length: 0.050}
solver: {method: lm, max_iterations: 200}
output: {dir: ../out/mukca-panda1-front}
evaluate:                          # held-out placements (the MUKCa protocol), not used in the fit
  - name: back-high
    series:
      - {name: hole_0, file: ../../shared/data/mukca/panda_1/back-high/hole_0.csv}
      - {name: hole_1, file: ../../shared/data/mukca/panda_1/back-high/hole_1.csv}
    length: 0.050
  - name: right
    series:
      - {name: hole_0, file: ../../shared/data/mukca/panda_1/right/hole_0.csv}
      - {name: hole_1, file: ../../shared/data/mukca/panda_1/right/hole_1.csv}
    length: 0.050
  - name: front (training)
    series:
      - {name: hole_0, file: ../../shared/data/mukca/panda_1/front/hole_0.csv}
      - {name: hole_1, file: ../../shared/data/mukca/panda_1/front/hole_1.csv}
    length: 0.050
