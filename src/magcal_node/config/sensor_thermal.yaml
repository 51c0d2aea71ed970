# Simulated magnetometer whose temperatures change during a session, so the time and
# temperature terms of the seed's eq. 7 (Orsted model) are observable. Keys left out keep
# the LEMI-011B-class defaults of sensor_lemi011b.yaml.

# The sensor head warms slowly from 12 degC and the electronics cool fast from 38 degC
# towards a 28 degC ambient: with time constants this different T_S - T_ref, T_A - T_ref
# and t are far from collinear over a 140 s session.
ambient_temperature_C: 28.0
temperature_C: 12.0
temperature_time_constant_s: 80.0
electronics_temperature_C: 38.0
electronics_temperature_time_constant_s: 25.0
# Larger temperature coefficients than the defaults, and slow drifts, to see them clearly.
offset_tempco_T_per_C: [2.0e-9, -1.5e-9, 1.0e-9]
sensitivity_tempco_per_C: [100.0e-6, 80.0e-6, 120.0e-6]
sensitivity_tempco_electronics_per_C: [30.0e-6, -20.0e-6, 25.0e-6]
offset_drift_T_per_s: [0.05e-9, -0.03e-9, 0.02e-9]
sensitivity_drift_per_s: [1.0e-7, -0.5e-7, 0.8e-7]
