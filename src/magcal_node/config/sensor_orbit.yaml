# Simulated fluxgate of the orbit scenario (magcal session --scenario orbit): an Orsted-class
# vector magnetometer with the seed's eq. 7 temperature and time terms, in real time (a day
# of orbit, not a sped-up chamber). Keys left out keep the LEMI-011B-class defaults.
# misalignment_rad is the unknown rotation from the star camera to the magnetometer (the
# vector fit's three angles): arcminutes, as a boom-mounted optical bench leaves it.

# Static errors (eq. 4-6): offsets of hundreds of nT, sensitivities off by 1e-3,
# non-orthogonalities of arcminutes.
offset_T: [350.0e-9, -220.0e-9, 180.0e-9]
sensitivity: [1.0012, 0.9991, 1.0005]
nonorthogonality_rad: [4.0e-4, -6.0e-4, 3.0e-4]
misalignment_rad: [5.0e-4, -8.0e-4, 1.2e-3]
# Noise 0.1 nT rms per 1 Hz reading, no non-linearity, a 5 pT output resolution.
noise_T: 0.1e-9
nonlinearity_T: 0.0
quantization_T: 5.0e-12
# eq. 7: bA [T/degC], SA and SS [1/degC], bt [T/s] (a few nT a day), St [1/s] (0.1-0.2 ppm
# a day).
offset_tempco_T_per_C: [0.5e-9, -0.3e-9, 0.4e-9]
sensitivity_tempco_electronics_per_C: [8.0e-6, -6.0e-6, 5.0e-6]
sensitivity_tempco_per_C: [30.0e-6, 25.0e-6, 35.0e-6]
offset_drift_T_per_s: [5.0e-14, -3.0e-14, 4.0e-14]
sensitivity_drift_per_s: [2.0e-12, -1.5e-12, 1.0e-12]
# Temperatures [degC]: eq. 7 reference and start values; the sensor head follows its air
# (sunlit or eclipse, the spacecraft's parameters) with 15 min, the electronics with 45 min.
reference_temperature_C: 20.0
temperature_C: 20.0
electronics_temperature_C: 20.0
ambient_temperature_C: 20.0
temperature_time_constant_s: 900.0
electronics_temperature_time_constant_s: 2700.0
temperature_drift_C_per_s: 0.0
electronics_temperature_drift_C_per_s: 0.0
temperature_noise_C: 0.01
rng_seed: 0
