# Real data with a model extension: the MUKCa project's second Panda ("panda_2"; platonics-delft,
# kinematics_calibration, MIT licence), ball in two sockets 0.050 m apart, trained on the
# front_center placement with each joint's compliance and lost motion under gravity
# (`elastostatic`, link masses from the shared masses file) and checked on the 8 other
# placements (`evaluate:` applies the fitted extension). Outputs: calibrated.urdf + extensions.yaml (use them together: `kincal score`
# applies the file beside the URDF, `kincal compensate --model out/mukca-panda2-elastic --targets T`).
# Needs ../shared/data (beside the project).
robot: {urdf: ../../shared/data/mukca/urdf/panda.urdf, base: panda_link0, tip: ball_link}
model: full
tool: {xyz: [0, 0, 0]}            # the ball centre is the tip link origin; its offset is estimated
parameters:
  - {match: "*", status: identify}
  - {match: "elastic.*.compliance", bounds: [0, 1.0e-4]}    # physical: 0 to 5.7 deg/(kN*m)
  - {match: "elastic.*.lost_motion", bounds: [0, 1.0e-3]}   # 0 to 3.4 arcmin
measurements:
  - name: front_center
    type: probe-point
    series:
      - {name: hole_0, file: ../../shared/data/mukca/panda_2/front_center/hole_0.csv}
      - {name: hole_1, file: ../../shared/data/mukca/panda_2/front_center/hole_1.csv}
  - {name: front_center_bar, type: distance, between: [front_center/hole_0, front_center/hole_1], length: 0.050}
  # compliance and lost motion per joint: q + c tau + b tanh(tau / 2 N*m)
  - {name: elastic, type: elastostatic, link_masses: ../../shared/data/mukca/panda-link-masses.yaml, lost_motion: 2}
solver: {method: lm, max_iterations: 200}
output: {dir: ../out/mukca-panda2-elastic}
evaluate:                          # held-out placements, not used in the fit
  - name: back_left
    series:
      - {name: hole_0, file: ../../shared/data/mukca/panda_2/back_left/hole_0.csv}
      - {name: hole_1, file: ../../shared/data/mukca/panda_2/back_left/hole_1.csv}
    length: 0.050
  - name: back_right
    series:
      - {name: hole_0, file: ../../shared/data/mukca/panda_2/back_right/hole_0.csv}
      - {name: hole_1, file: ../../shared/data/mukca/panda_2/back_right/hole_1.csv}
    length: 0.050
  - name: front_left
    series:
      - {name: hole_0, file: ../../shared/data/mukca/panda_2/front_left/hole_0.csv}
      - {name: hole_1, file: ../../shared/data/mukca/panda_2/front_left/hole_1.csv}
    length: 0.050
  - name: front_right
    series:
      - {name: hole_0, file: ../../shared/data/mukca/panda_2/front_right/hole_0.csv}
      - {name: hole_1, file: ../../shared/data/mukca/panda_2/front_right/hole_1.csv}
    length: 0.050
  - name: high
    series:
      - {name: hole_0, file: ../../shared/data/mukca/panda_2/high/hole_0.csv}
      - {name: hole_1, file: ../../shared/data/mukca/panda_2/high/hole_1.csv}
    length: 0.050
  - name: mid-high
    series:
      - {name: hole_0, file: ../../shared/data/mukca/panda_2/mid-high/hole_0.csv}
      - {name: hole_1, file: ../../shared/data/mukca/panda_2/mid-high/hole_1.csv}
    length: 0.050
  - name: mid_left
    series:
      - {name: hole_0, file: ../../shared/data/mukca/panda_2/mid_left/hole_0.csv}
      - {name: hole_1, file: ../../shared/data/mukca/panda_2/mid_left/hole_1.csv}
    length: 0.050
  - name: mid_right
    series:
      - {name: hole_0, file: ../../shared/data/mukca/panda_2/mid_right/hole_0.csv}
      - {name: hole_1, file: ../../shared/data/mukca/panda_2/mid_right/hole_1.csv}
    length: 0.050
