# A Helmholtz coil's certificate for `magcal fit|session --reference-certificate`: standard
# uncertainties (1-sigma, GUM Type B) of how far the coil is from what it is commanded to do.
# SI units (tesla, seconds, radians); ppm for the coil constants. Not a ROS params file.
# These values cover the default simulated coil (src/helmholtz_sim/config/helmholtz_coil.yaml:
# constants 120, -80, 50 ppm; angles 2e-4, -1e-4, 1.5e-4 rad; residual 3, -2, 5 nT drifting
# by a 1 nT sinusoid of 300 s period).
kind: coil
# Relative error of each axis' coil constant (x, y, z) [ppm].
coil_constant_std_ppm: [100.0, 100.0, 100.0]
# Angles u1, u2, u3 of the coil axes (the seed's eq. 6) [rad]; 2e-4 rad is 41 arcsec.
nonorthogonality_std_rad: [2.0e-4, 2.0e-4, 2.0e-4]
# Field left at zero command (the compensated Earth field), per axis [T].
residual_field_std_T: [4.0e-9, 4.0e-9, 4.0e-9]
# How fast that residual may drift, per axis [T/s] (over a session of T s it moves the
# offsets by its mean change, drift x T / 2). Optional, default 0.
residual_drift_std_T_per_s: [2.0e-11, 2.0e-11, 2.0e-11]
# White field noise, rms per axis [T] (statistical: already in the fit's residual).
field_noise_T: 2.0e-11
