# Parameters of the simulated Helmholtz coil, the defaults spelled out:
#   ros2 run helmholtz_sim helmholtz_coil --ros-args --params-file <this file>
# (in this workspace: install/helmholtz_sim/lib/helmholtz_sim/helmholtz_coil --ros-args ...).
# SI units: tesla, seconds, radians; ppm for the coil constants. Doubles need a decimal point.
# The wildcard applies them whatever the node's namespace (-r __ns:=/ns1).
/**/helmholtz_coil:
  ros__parameters:
    # The coil is the source of /clock; its stamps come from its own tick counter and its
    # timer runs on the steady clock, so it never reads its node clock (true works as well:
    # the node clock then follows the /clock it publishes, at the cost of a subscription).
    use_sim_time: false
    # Sequence: F'SATI-like, 200 vectors of 50 uT over the sphere, axes and diagonals in.
    steps: 200
    field_T: 50.0e-6
    rng_seed: 0
    include_axes_and_diagonals: true
    # Timing [s of sim time]: each step settles, then dwells; 200 * 0.7 s = 140 s.
    settle_time_s: 0.2
    dwell_time_s: 0.5
    start_time_s: 0.0
    start_delay_s: 10.0
    autostart: true
    # A start at a fixed sim time (0: start_delay_s after the start), and the pace until then
    # and from idle_after_s [s, sim] after the sequence completed (0: speed); magcal session
    # sets both, so that a session is reproducible and idles once its sequence is done.
    start_at_s: 0.0
    speed_until_start: 0.0
    idle_after_s: 2.0
    # Sim time: a 10 ms tick, 10 sim seconds per wall second (140 s sim in 14 s wall);
    # the tick timer wakes (and publishes /clock) every 5 ms of wall time.
    tick_s: 0.01
    speed: 10.0
    wakeup_period_s: 0.005
    max_ticks_per_wakeup: 50
    frame_id: coil
    # Coil imperfections (ideal: true switches them all off).
    ideal: false
    coil_constant_error_ppm: [120.0, -80.0, 50.0]
    coil_nonorthogonality_rad: [2.0e-4, -1.0e-4, 1.5e-4]
    residual_field_T: [3.0e-9, -2.0e-9, 5.0e-9]
    residual_drift_amplitude_T: [1.0e-9, 1.0e-9, 1.0e-9]
    residual_drift_period_s: 300.0
    residual_random_walk_T_per_sqrt_s: 2.0e-11
    field_noise_T: 2.0e-11
    coil_time_constant_s: 0.01
