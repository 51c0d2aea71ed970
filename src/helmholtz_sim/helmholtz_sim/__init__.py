"""The simulated calibration lab: a three-axis Helmholtz coil."""
