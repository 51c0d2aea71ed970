# Parameters of the calibration node, for
#   ros2 run magcal_node calibration_node --ros-args --params-file <this file>
# The wildcard applies them whatever the node's namespace.
/**/calibration_node:
  ros__parameters:
    use_sim_time: false        # true when a simulator publishes /clock
    model: linear12            # linear12 | orsted
    method: auto               # auto | vector | scalar | thin_shell_bisection | orsted
    robust: true               # Huber weights; rejected samples are counted and reported
    min_steps: 0               # settled steps before a fit (0: the method's minimum)
    extra_settle_s: 0.0        # readings discarded after the coil reports settled [s]
    outlier_cut: 4.5           # robust sigmas beyond which a reading of a step is rejected
    min_readings_per_step: 3
    frame_id: ''               # accept only this sensor frame ('' : the first one seen)
    autofit: true              # fit when the coil sequence completes
    output_dir: ''             # where ~/save_calibration writes ('' : working directory)
    output_file: calibration.yaml
    reliable_input: false      # reliable QoS on magnetic_field instead of sensor-data QoS
    fit_timeout_s: 120.0
    steps: coil                # coil: samples are coil steps; free: a sensor turned by hand
    # free mode: the modulus is field_T [T] (reference: field), or IGRF-14 at a site with
    # site_latitude_deg, site_longitude_deg [deg], site_altitude_m [m], date (YYYY-MM-DD),
    # or the scalar_field topic (reference: scalar); inclination_deg [deg] names the missing
    # directions up or down for a constant field_T.
    max_rate_rad_s: 2.0        # free mode: readings turning faster [rad/s] are left out
