# Parameters of the simulated Overhauser-class scalar magnetometer, the defaults spelled out:
#   ros2 run helmholtz_sim scalar_reference --ros-args --params-file <this file>
# The wildcard applies them whatever the node's namespace (-r __ns:=/ns1).
/**/scalar_reference:
  ros__parameters:
    use_sim_time: true
    # Readings per second of sim time [Hz], white noise rms [T], absolute error [T].
    rate_hz: 4.0
    noise_T: 0.1e-9
    offset_T: 0.0
    rng_seed: 0
    frame_id: overhauser
