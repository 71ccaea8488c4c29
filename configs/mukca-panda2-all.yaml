# Real data: all 9 placements of the MUKCa project's second Panda ("panda_2"; platonics-delft,
# kinematics_calibration, MIT licence): a ball in two sockets 0.050 m apart, each placement one
# probe-point measurement with its distance. For cross-validation (leave one placement out):
#   kincal cross-validate configs/mukca-panda2-all.yaml --sweep prior.scale=0,0.5,1,2
# Needs ../shared/data (beside the project).
robot: {urdf: ../../shared/data/mukca/urdf/panda.urdf, base: panda_link0, tip: ball_link}
tool: {xyz: [0, 0, 0]}
measurements:
  - name: back_left
    type: probe-point
    series:
      - {name: hole_0, file: ../../shared/data/mukca/panda_2/back_left/hole_0.csv}
      - {name: hole_1, file: ../../shared/data/mukca/panda_2/back_left/hole_1.csv}
  - {name: back_left_bar, type: distance, between: [back_left/hole_0, back_left/hole_1], length: 0.050}
  - name: back_right
    type: probe-point
    series:
      - {name: hole_0, file: ../../shared/data/mukca/panda_2/back_right/hole_0.csv}
      - {name: hole_1, file: ../../shared/data/mukca/panda_2/back_right/hole_1.csv}
  - {name: back_right_bar, type: distance, between: [back_right/hole_0, back_right/hole_1], length: 0.050}
  - name: front_center
    type: probe-point
    series:
      - {name: hole_0, file: ../../shared/data/mukca/panda_2/front_center/hole_0.csv}
      - {name: hole_1, file: ../../shared/data/mukca/panda_2/front_center/hole_1.csv}
  - {name: front_center_bar, type: distance, between: [front_center/hole_0, front_center/hole_1], length: 0.050}
  - name: front_left
    type: probe-point
    series:
      - {name: hole_0, file: ../../shared/data/mukca/panda_2/front_left/hole_0.csv}
      - {name: hole_1, file: ../../shared/data/mukca/panda_2/front_left/hole_1.csv}
  - {name: front_left_bar, type: distance, between: [front_left/hole_0, front_left/hole_1], length: 0.050}
  - name: front_right
    type: probe-point
    series:
      - {name: hole_0, file: ../../shared/data/mukca/panda_2/front_right/hole_0.csv}
      - {name: hole_1, file: ../../shared/data/mukca/panda_2/front_right/hole_1.csv}
  - {name: front_right_bar, type: distance, between: [front_right/hole_0, front_right/hole_1], length: 0.050}
  - name: high
    type: probe-point
    series:
      - {name: hole_0, file: ../../shared/data/mukca/panda_2/high/hole_0.csv}
      - {name: hole_1, file: ../../shared/data/mukca/panda_2/high/hole_1.csv}
  - {name: high_bar, type: distance, between: [high/hole_0, high/hole_1], length: 0.050}
  - name: mid-high
    type: probe-point
    series:
      - {name: hole_0, file: ../../shared/data/mukca/panda_2/mid-high/hole_0.csv}
      - {name: hole_1, file: ../../shared/data/mukca/panda_2/mid-high/hole_1.csv}
  - {name: mid-high_bar, type: distance, between: [mid-high/hole_0, mid-high/hole_1], length: 0.050}
  - name: mid_left
    type: probe-point
    series:
      - {name: hole_0, file: ../../shared/data/mukca/panda_2/mid_left/hole_0.csv}
      - {name: hole_1, file: ../../shared/data/mukca/panda_2/mid_left/hole_1.csv}
  - {name: mid_left_bar, type: distance, between: [mid_left/hole_0, mid_left/hole_1], length: 0.050}
  - name: mid_right
    type: probe-point
    series:
      - {name: hole_0, file: ../../shared/data/mukca/panda_2/mid_right/hole_0.csv}
      - {name: hole_1, file: ../../shared/data/mukca/panda_2/mid_right/hole_1.csv}
  - {name: mid_right_bar, type: distance, between: [mid_right/hole_0, mid_right/hole_1], length: 0.050}
output: {dir: ../out/mukca-panda2-all}
