# Simulated magnetometer for the Orsted scalar session (magcal session --scenario orsted): an
# Orsted-class fluxgate with the seed's eq. 7 temperature and time terms, in a two-zone
# thermal chamber (the rotating_platform's chamber program drives both temperatures; the
# driver's thermal model lets each zone's temperature follow its air with its own time
# constant). Keys left out keep the LEMI-011B-class defaults of sensor_lemi011b.yaml.
# Times are sped up: a real sensor head settles in tens of minutes, here in tens of seconds,
# and the drifts are hours' worth over a few minutes of sim time.

# Static errors (eq. 4-6).
offset_T: [150.0e-9, -90.0e-9, 60.0e-9]
sensitivity: [1.0012, 0.9991, 1.0005]
nonorthogonality_rad: [1.2e-3, -0.8e-3, 0.5e-3]
misalignment_rad: [1.0e-3, -2.0e-3, 1.5e-3]
# Noise 0.1 nT rms per sample; the Orsted fluxgate's non-linearity was negligible (so the
# 24-parameter model is exact); a 5 pT output resolution.
noise_T: 0.1e-9
nonlinearity_T: 0.0
quantization_T: 5.0e-12
# eq. 7: bA [T/degC], SA and SS [1/degC], bt [T/s], St [1/s].
offset_tempco_T_per_C: [0.5e-9, -0.3e-9, 0.4e-9]
sensitivity_tempco_electronics_per_C: [8.0e-6, -6.0e-6, 5.0e-6]
sensitivity_tempco_per_C: [30.0e-6, 25.0e-6, 35.0e-6]
offset_drift_T_per_s: [1.0e-12, -0.6e-12, 0.8e-12]
sensitivity_drift_per_s: [2.0e-10, -1.5e-10, 1.0e-10]
# Temperatures [degC]: eq. 7 reference, start values (the chamber's air until its program
# begins), time constants with which sensor head and electronics follow their zone's air [s].
reference_temperature_C: 20.0
temperature_C: 20.0
electronics_temperature_C: 20.0
ambient_temperature_C: 20.0
temperature_time_constant_s: 30.0
electronics_temperature_time_constant_s: 12.0
temperature_drift_C_per_s: 0.0
electronics_temperature_drift_C_per_s: 0.0
temperature_noise_C: 0.01
rng_seed: 0
