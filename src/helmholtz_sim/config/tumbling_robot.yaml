# Parameters of the simulated robot turned by hand (magcal session --scenario tumble), the
# defaults spelled out:
#   ros2 run helmholtz_sim tumbling_robot --ros-args --params-file <this file>
# SI units: tesla, seconds, radians (angles of the gap in degrees); site in degrees and metres.
/**/tumbling_robot:
  ros__parameters:
    # The site (default: Brorfelde, Denmark), the date of the IGRF-14 evaluation ('' = today,
    # UTC), the crustal field IGRF lacks and the diurnal variation (north east down).
    site_latitude_deg: 55.625
    site_longitude_deg: 11.672
    site_altitude_m: 80.0
    date: ''
    crustal_field_T: [1.2e-07, -4.0e-08, 2.3e-07]
    diurnal_amplitude_T: [2.0e-08, 8.0e-09, -1.2e-08]
    diurnal_period_s: 86400.0
    time_of_day_s: 36000.0
    # The sensor: magcal_node's sensor YAML keys ('' = the LEMI-011B-class defaults); the
    # rng_seed of its noise (-1 = the sensor config's).
    sensor_config: ''
    sensor_rng_seed: -1
    # The hand: rng_seed, how long, how fast (random walk rms, most, time constants), pauses.
    rng_seed: 0
    duration_s: 45.0
    rate_hz: 100.0
    temperature_rate_hz: 1.0
    rate_rad_s: 1.0
    max_rate_rad_s: 1.8
    walk_time_s: 1.5
    hand_time_s: 0.25
    turn_s: [3.0, 6.0]
    pause_s: [0.8, 1.6]
    ramp_s: 0.4
    # Nobody turns a robot upside down: gap_axis never comes within gap_half_angle_deg of down.
    gap_axis: [0.0, 0.0, 1.0]
    gap_half_angle_deg: 30.0
    steer_margin_deg: 10.0
    # Stamps (< 0: the wall clock at the start), when to begin, whether to exit at the end.
    start_time_s: -1.0
    wait_for_subscribers: 0
    exit_at_end: true
    # Sim seconds per wall second and the tick timer.
    speed: 1.0
    wakeup_period_s: 0.005
    max_ticks_per_wakeup: 50
    frame_id: imu_link
