# Parameters of the magnetometer driver, the defaults spelled out:
#   ros2 run magcal_node magnetometer_driver --ros-args --params-file <this file>
# (in this workspace: install/magcal_node/lib/magcal_node/magnetometer_driver --ros-args ...).
# SI units. All parameters are read once at start-up.
# The wildcard applies them whatever the node's namespace (-r __ns:=/ns1).
/**/magnetometer_driver:
  ros__parameters:
    # In a simulated session every node runs on the coil's /clock.
    use_sim_time: true
    # 'sim': sim/produced_field through the sensor model; 'serial': a real sensor.
    backend: sim
    frame_id: magnetometer
    # false: sensor-data QoS (best effort). true: reliable, keep last 1000, for lossless
    # sessions when the subscriber asks for reliable too.
    reliable: false
    diagnostics_period_s: 1.0
    # /diagnostics: the sample rate expected [Hz, by stamps] (0: rate_hz for sim, not
    # checked for serial) and how long without a sample is stale [s, wall].
    expected_rate_hz: 0.0
    stale_timeout_s: 2.0

    # sim backend. sensor_config: a sensor YAML (see sensor_lemi011b.yaml, installed next to
    # this file); '' uses the same LEMI-011B-class values built in.
    sensor_config: ''
    # RNG seed of the simulated noise; -1 keeps the rng_seed of the sensor config.
    rng_seed: -1
    rate_hz: 100.0
    temperature_rate_hz: 10.0

    # serial backend: one reading per line, e.g. '12034.5,-3302.25,45011.0' in nT.
    port: /dev/ttyUSB0
    baud: 115200
    # bx, by, bz, temp_sensor, temp_electronics, skip
    fields: [bx, by, bz]
    # ',' ';' or 'whitespace'
    separator: ','
    # T, mT, uT, nT, pT, G, mG, or counts (with counts_per_tesla)
    units: nT
    counts_per_tesla: 0.0
    # Noise of the sensor, for the covariance / variance fields (0: unknown).
    measurement_noise_T: 0.0
    temperature_noise_C: 0.0
    # Reopening a lost port: first delay, doubling up to the cap [s].
    reconnect_initial_s: 0.1
    reconnect_max_s: 5.0
