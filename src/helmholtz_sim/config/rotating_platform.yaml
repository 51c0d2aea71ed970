# Parameters of the simulated rotating platform (the Orsted calibration site), the defaults
# spelled out:
#   ros2 run helmholtz_sim rotating_platform --ros-args --params-file <this file>
# SI units: tesla, seconds, degrees Celsius; site in degrees and metres. Doubles need a point.
# The wildcard applies them whatever the node's namespace (-r __ns:=/ns1).
/**/rotating_platform:
  ros__parameters:
    # The site (default: Brorfelde, Denmark) and the date of the IGRF-14 evaluation
    # ('' = today, UTC).
    site_latitude_deg: 55.625
    site_longitude_deg: 11.672
    site_altitude_m: 80.0
    date: ''
    # What IGRF does not have: the site's crustal field, and the diurnal variation (24 h;
    # a session of minutes sees a slice), north east down [T].
    crustal_field_T: [120.0e-9, -40.0e-9, 230.0e-9]
    diurnal_amplitude_T: [20.0e-9, 8.0e-9, -12.0e-9]
    diurnal_period_s: 86400.0
    time_of_day_s: 36000.0
    # Attitudes per plateau, spread over the sphere (the seed's 84), seeded.
    attitudes: 84
    rng_seed: 0
    include_axes_and_diagonals: true
    # Chamber plateaus: the sensor head's zone and the electronics' zone [degC], one each per
    # plateau; back to 10 degC at the end so that drift and temperature separate.
    chamber_sensor_C: [10.0, 40.0, 25.0, 10.0]
    chamber_electronics_C: [30.0, 15.0, 40.0, 20.0]
    # Timing [s of sim time]: the first step of a plateau settles plateau_settle_s more;
    # 4 x (30 + 84 x 0.75) s = 372 s.
    plateau_settle_s: 30.0
    settle_time_s: 0.25
    dwell_time_s: 0.5
    start_delay_s: 5.0
    align_s: 1.0
    site_field_period_s: 0.25
    start_time_s: 0.0
    # A start at a fixed sim time (0: start_delay_s after the start), and the pace until then
    # and from idle_after_s [s, sim] after the run completed (0: speed); magcal session sets
    # both, for a timeline that does not depend on wall time.
    start_at_s: 0.0
    speed_until_start: 0.0
    idle_after_s: 2.0
    autostart: false
    # Sim time as the coil's: 10 ms ticks at 10x wall time.
    tick_s: 0.01
    speed: 10.0
    wakeup_period_s: 0.005
    max_ticks_per_wakeup: 50
    frame_id: platform
