# Simulated magnetometer: a MEMS compass (LIS3MDL class, +-4 G range) mounted on a robot,
# whose motors, battery and screws add tens of microtesla of hard iron. The sensor that the
# first sessions refused ("every real sensor calibrates"); a live session with it is tested.
# Forward model (magcal_node/sensor/model.py): raw = S P R B + b (+ non-linearity, noise,
# quantization). SI units throughout; keys left out keep the LEMI-011B defaults.

# Hard iron: offsets of 20-40 uT [T].
offset_T: [32.0e-6, -24.0e-6, 38.0e-6]
# Per-axis gain 0.9-1.1 [raw T per T].
sensitivity: [1.082, 0.915, 1.037]
# Axis angles u1, u2, u3 of the seed's eq. 6 [rad] (about a degree).
nonorthogonality_rad: [0.015, -0.011, 0.019]
# Mounted a few degrees off the coil axes, R = Rz(rz) Ry(ry) Rx(rx) of (rx, ry, rz) [rad].
misalignment_rad: [0.035, -0.052, 0.087]
# White noise per axis per sample, rms [T] (1 mGauss rms, a quiet MEMS at 100 Hz).
noise_T: 0.1e-6
# Cubic non-linearity at a full-scale component [T], and the +-4 G range.
nonlinearity_T: 20.0e-9
full_scale_T: 400.0e-6
# One LSB at +-4 G (6842 LSB/G) [T].
quantization_T: 14.6e-9
# A MEMS offset moves with temperature; the session holds the temperature constant.
offset_tempco_T_per_C: [5.0e-9, -4.0e-9, 3.0e-9]
sensitivity_tempco_per_C: [50.0e-6, 40.0e-6, 60.0e-6]
sensitivity_tempco_electronics_per_C: [0.0, 0.0, 0.0]
rng_seed: 7
