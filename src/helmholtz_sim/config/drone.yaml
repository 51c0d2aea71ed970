# Parameters of the simulated multirotor (magcal session --scenario drone), the defaults
# spelled out:
#   ros2 run helmholtz_sim drone --ros-args --params-file <this file>
# SI units: tesla, seconds, metres, amperes, volts; angles in degrees; site in degrees and
# metres. See helmholtz_sim/drone_motion.py for the model.
/**/drone:
  ros__parameters:
    # Geodetic latitude of the site [deg].
    site_latitude_deg: 55.625
    # Longitude of the site [deg, east].
    site_longitude_deg: 11.672
    # Altitude of the site [m].
    site_altitude_m: 80.0
    # Date of the IGRF evaluation, YYYY-MM-DD ('': today, UTC).
    date: ''
    # Crustal field of the site, not in IGRF, north east down [T].
    crustal_field_T: [1.2e-07, -4.0e-08, 2.3e-07]
    # Amplitude of the diurnal variation, north east down [T].
    diurnal_amplitude_T: [2.0e-08, 8.0e-09, -1.2e-08]
    # Period of the diurnal variation [s].
    diurnal_period_s: 86400.0
    # Time of day at sim time 0 [s] (the diurnal phase).
    time_of_day_s: 36000.0
    # Sensor YAML file (magcal_node's keys; '': LEMI-011B defaults).
    sensor_config: ''
    # RNG seed of the sensor's noise (-1: the sensor config's rng_seed).
    sensor_rng_seed: -1
    # RNG seed of the flight, the AHRS error and the current and GPS noise.
    rng_seed: 0
    # Sim time of the flight [s].
    duration_s: 90.0
    # Magnetometer readings and AHRS attitudes per sim second [Hz].
    rate_hz: 100.0
    # BatteryState messages per sim second [Hz].
    battery_rate_hz: 10.0
    # NavSatFix messages per sim second [Hz].
    gps_rate_hz: 5.0
    # Flight speed [m/s].
    speed_m_s: 8.0
    # Altitude of the flight above the site [m].
    altitude_m: 40.0
    # Turns head home beyond this distance [m].
    home_radius_m: 150.0
    # Range of the length of a manoeuvre [s].
    segment_s: [2.5, 5.0]
    # Time from one manoeuvre to the next [s].
    transition_s: 1.0
    # Weights of cruise, turn, climb, dive, roll in the draw.
    manoeuvre_weights: [1.0, 3.0, 1.5, 1.5, 2.0]
    # Range of the bank of a turn [deg].
    bank_deg: [20.0, 55.0]
    # Range of the pitch of a climb or dive [deg].
    pitch_deg: [20.0, 45.0]
    # Throttle of level flight (0..1).
    hover_throttle: 0.45
    # Range of the throttle offset drawn per manoeuvre (the motors up and down).
    throttle_swing: [-0.25, 0.35]
    # Time constant of the motors following the throttle [s].
    motor_time_s: 0.15
    # Current at zero throttle (avionics) [A].
    idle_current_A: 1.5
    # Current added at full throttle [A].
    max_current_A: 60.0
    # Cells of the battery in series.
    cells: 4
    # Capacity of the battery [Ah].
    capacity_Ah: 5.0
    # Internal resistance of the battery [ohm].
    internal_ohm: 0.025
    # White noise of the reported current, rms [A].
    current_noise_A: 0.05
    # Stray field at the magnetometer per ampere drawn, body frame [T/A].
    stray_field_T_per_A: [3.0e-07, -2.0e-07, 6.0e-07]
    # Delay of the stray field after the reported current [s].
    stray_delay_s: 0.06
    # Mounting of the magnetometer, sensor to body, roll pitch yaw (R = Rz Ry Rx) [deg].
    mounting_rpy_deg: [0.0, 0.0, 45.0]
    # White noise of the AHRS attitude per world axis (x, y tilt; z heading), rms [deg].
    ahrs_noise_deg: [0.03, 0.03, 0.06]
    # Slow bias of the AHRS attitude per world axis, rms [deg].
    ahrs_bias_deg: [0.1, 0.1, 0.2]
    # Time constant of the AHRS bias [s].
    ahrs_bias_time_s: 30.0
    # White noise of the GPS fix, horizontal and vertical, rms [m].
    gps_noise_m: [1.5, 3.0]
    # Write the flight's truth here (YAML; '': only the log).
    truth_file: ''
    # Reliable QoS on every topic instead of sensor-data QoS.
    reliable: false
    # Stamp of the first reading [s] (< 0: the wall clock then).
    start_time_s: -1.0
    # Begin once this many subscribers match each wait_topics.
    wait_for_subscribers: 0
    # The topics whose subscribers wait_for_subscribers counts.
    wait_topics: [imu/mag]
    # Wall time from the subscribers matched to the flight (their DDS matching) [s].
    start_delay_s: 0.0
    # Exit when the flight has run for duration_s.
    exit_at_end: true
    # Sim seconds per wall second.
    speed: 1.0
    # Wall time between two wakeups of the tick timer [s].
    wakeup_period_s: 0.005
    # Most ticks one wakeup runs before sim time slips.
    max_ticks_per_wakeup: 50
    # frame_id of the magnetometer readings.
    frame_id: mag_link
    # frame_id of the AHRS attitude (the body, FLU).
    imu_frame_id: base_link
    # frame_id of the GPS fix.
    gps_frame_id: gps_link
