# Simulated magnetometer without any error: raw = B exactly (for tests with a known truth).
offset_T: [0.0, 0.0, 0.0]
sensitivity: [1.0, 1.0, 1.0]
nonorthogonality_rad: [0.0, 0.0, 0.0]
misalignment_rad: [0.0, 0.0, 0.0]
noise_T: 0.0
nonlinearity_T: 0.0
quantization_T: 0.0
offset_tempco_T_per_C: [0.0, 0.0, 0.0]
offset_drift_T_per_s: [0.0, 0.0, 0.0]
sensitivity_tempco_per_C: [0.0, 0.0, 0.0]
sensitivity_tempco_electronics_per_C: [0.0, 0.0, 0.0]
sensitivity_drift_per_s: [0.0, 0.0, 0.0]
temperature_noise_C: 0.0
