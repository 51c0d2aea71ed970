# Parameters of the calibration node, for
#   ros2 run magcal_node calibration_node --ros-args --params-file <this file>
# The wildcard applies them whatever the node's namespace.
/**/calibration_node:
  ros__parameters:
    use_sim_time: false        # true when a simulator publishes /clock
    model: linear12            # linear12 | orsted
    reference: vector          # vector | scalar | field | attitude (the vehicle's attitude)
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
    # attitude mode (reference: attitude): readings against IGRF-14 rotated by the vehicle's
    # attitude, its currents as stray-field terms (site_* and date as above, or a NavSatFix).
    attitude_topic: imu/data   # Imu | QuaternionStamped | PoseStamped | Odometry
    attitude_type: ''          # '' : found on the graph
    position_topic: ''         # a sensor_msgs/NavSatFix topic ('' : the site_* parameters)
    # current_topics: [/battery_state, '/esc/status:throttle']   # TOPIC or TOPIC:FIELD
    attitude_std_deg: 0.3      # the attitude's white 1-sigma error per axis [deg]
    field_model_std_T: 1.5e-7  # prior of the field model's constant error per component [T]
    attitude_bias_std_deg: [0.2, 0.2, 0.2]   # the attitude's slow bias per world axis [deg]
    attitude_bias_time_s: 30.0 # its time constant [s] (.inf: constant)
    max_attitude_gap_s: 0.5    # readings in a longer gap of the attitude are left out [s]
    max_delay_s: 1.0           # the longest delay of a channel's stray field [s]
    estimate_delays: true
    fit_period_s: 5.0          # fit what is held this often [wall s] for the guidance
