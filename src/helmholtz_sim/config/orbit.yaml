# Parameters of the simulated satellite (magcal session --scenario orbit), the defaults
# spelled out:
#   ros2 run helmholtz_sim orbit --ros-args --params-file <this file>
# SI units: tesla, seconds, ampere, degrees Celsius. Doubles need a point. Frames: TEME for
# the orbit, the field model and the camera attitude (see helmholtz_sim/orbit_model.py).
/**/orbit:
  ros__parameters:
    # The orbit: a synthetic near-polar LEO like Orsted's (96.5 deg, 670-850 km), epoch
    # 2026-12-24 00:00 UTC (the same text as config/orbit_tle.txt); tle_file overrides it.
    tle: "1 99901U 26001A   26358.00000000  .00000100  00000-0  25000-4 0  9993\n2 99901  96.5000 250.0000 0110000 140.0000 220.0000 14.42618245    16\n"
    tle_file: ''
    # One day of readings at 1 Hz from the TLE epoch (start_unix_s 0).
    days: 1.0
    period_s: 1.0
    start_unix_s: 0.0
    # Attitude: nadir-pointing turned about the nadir axis every 10 min ('nadir': not turned).
    attitude: spin
    spin_period_s: 600.0
    # The fluxgate ('': magcal_node's config/sensor_orbit.yaml).
    sensor_config: ''
    # What IGRF-14 lacks (the vector fit's model-error floor) [T].
    crustal_rms_T: 3.0e-9
    external_rms_T: 2.0e-9
    # Star camera noise per axis [arcsec], Overhauser noise [T].
    camera_noise_arcsec: 3.0
    scalar_noise_T: 0.1e-9
    # Stray field at the fluxgate per magnetorquer current [T/A], 3x3 row-major, column k
    # channel k (0.2-1.2 nT/mA), and the largest current [A].
    magnetorquer_coupling_T_per_A: [0.9e-6, -0.3e-6, 0.2e-6, 0.4e-6, 1.2e-6, -0.5e-6, -0.2e-6, 0.6e-6, 0.8e-6]
    magnetorquer_max_A: 0.1
    # The zones' air in sunlight and in eclipse [degC] (the sensor config's time constants).
    sunlit_sensor_C: 26.0
    eclipse_sensor_C: 6.0
    sunlit_electronics_C: 24.0
    eclipse_electronics_C: 14.0
    # An injected offset drift [T/s] from drift_start_s [s of the session] (zero: none).
    drift_start_s: 0.0
    drift_offset_T_per_s: [0.0, 0.0, 0.0]
    rng_seed: 0
    # Publishing: sim seconds per wall second, wakeups, field model and temperatures every
    # slow_every readings, flow control against orbit/received (magcal session sets it).
    speed: 600.0
    wakeup_period_s: 0.02
    max_per_wakeup: 200
    autostart: false
    slow_every: 10
    flow_control: false
    max_lead: 1000
