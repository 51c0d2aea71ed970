# Sensor of the bags/outliers_drift session: the LEMI-011B-class defaults of
# src/magcal_node/config/sensor_lemi011b.yaml with a drifting offset (bt of the seed's eq. 7).
# Every key not given here keeps the driver's default (magcal_node/sensor_model.py).
offset_T: [150.0e-9, -90.0e-9, 60.0e-9]
sensitivity: [1.0012, 0.9991, 1.0005]
nonorthogonality_rad: [1.2e-3, -0.8e-3, 0.5e-3]
misalignment_rad: [1.0e-3, -2.0e-3, 1.5e-3]
# Offset drift [T/s of sim time]: about 2 nT per axis over the 40-step sequence.
offset_drift_T_per_s: [5.0e-11, -5.0e-11, 3.0e-11]
