# Simulated magnetometer: a LEMI-011B-class three-axis fluxgate (the F'SATI sensor of the
# seed paper). These are exactly the driver's built-in defaults (sensor_config: '').
# Forward model (magcal_node/sensor/model.py): raw = S P R B + b (+ non-linearity, noise,
# quantization), with S and b per the seed's eq. 7. SI units throughout; every key optional.

# Offset b0 of each axis at the reference conditions [T].
offset_T: [150.0e-9, -90.0e-9, 60.0e-9]
# Sensitivity S0 of each axis [raw T per T]; 1 is ideal.
sensitivity: [1.0012, 0.9991, 1.0005]
# Axis angles u1, u2, u3 of the seed's eq. 6 [rad].
nonorthogonality_rad: [1.2e-3, -0.8e-3, 0.5e-3]
# Sensor frame against the coil frame, R = Rz(rz) Ry(ry) Rx(rx) of (rx, ry, rz) [rad].
misalignment_rad: [1.0e-3, -2.0e-3, 1.5e-3]
# White noise per axis per sample, rms [T].
noise_T: 0.1e-9
# Cubic non-linearity: this much [T] at a full-scale component, nonlinearity_T * (y/FS)^3.
nonlinearity_T: 2.0e-9
full_scale_T: 65.0e-6
# Quantization step of the output [T]; 0 for none.
quantization_T: 10.0e-12
# eq. 7 offset terms: bA per degC of electronics temperature [T/degC], bt per second [T/s].
offset_tempco_T_per_C: [0.1e-9, -0.1e-9, 0.05e-9]
offset_drift_T_per_s: [0.0, 0.0, 0.0]
# eq. 7 sensitivity terms: SS per degC of sensor temperature, SA per degC of electronics
# temperature [1/degC], St per second [1/s].
sensitivity_tempco_per_C: [20.0e-6, 15.0e-6, 25.0e-6]
sensitivity_tempco_electronics_per_C: [5.0e-6, -4.0e-6, 3.0e-6]
sensitivity_drift_per_s: [0.0, 0.0, 0.0]
# Temperatures [degC]: reference of eq. 7, start values and linear drifts [degC/s], and a
# first-order approach to the ambient with a time constant [s] each (0: none).
reference_temperature_C: 20.0
temperature_C: 20.0
electronics_temperature_C: 20.0
temperature_drift_C_per_s: 0.0
electronics_temperature_drift_C_per_s: 0.0
ambient_temperature_C: 20.0
temperature_time_constant_s: 0.0
electronics_temperature_time_constant_s: 0.0
# Noise of the temperature readings, rms [degC].
temperature_noise_C: 0.01
# rng_seed of the noise generator.
rng_seed: 0
