# A ROS 2 probe session recorded with `ros2 bag record /joint_states` (MCAP, CDR): kincal finds
# the stationary dwells (one measurement pose each, the dwell mean), groups them into series by
# clustering the nominal tool points, and calibrates. Needs ../shared/data beside the project.
robot: {dh: ../robots/ur10e.dh.yaml}
model: dh
units: {length: mm, angle: deg}
tool: {xyz: [0, 0, 150], init: pivot}   # approximate probe length for grouping; pivot refines it
parameters:
  - {match: "*", status: identify}
measurements:
  - name: session
    type: probe-point
    file: ../../shared/data/ros2/ur10e-probe-session.mcap
    topic: /joint_states
    dwell: {speed_threshold: 0.01, min_duration: 0.5, trim: 0.1}   # rad/s, s, s
    cluster_distance: 0.05                                          # m between series
solver: {method: lm, max_iterations: 100}
output: {dir: ../out/ur10e-mcap, mcap: true}
