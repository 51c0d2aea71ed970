# Coil of the bags/outliers_drift session: the simulator's default, non-ideal coil (coil
# constants, non-orthogonality, a (3, -2, 5) nT constant residual field) whose residual field
# drifts by several nT during the session: a 200 s sinusoid of 6, 5 and 4 nT per axis (the
# default is 1 nT over 300 s). Keys not given keep the coil node's defaults.
residual_drift_amplitude_T: [6.0e-9, -5.0e-9, 4.0e-9]
residual_drift_period_s: 200.0
