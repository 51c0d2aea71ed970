# Progress of a calibration node while it accumulates samples.

# Stamp of the status; frame_id: the sensor frame.
std_msgs/Header header
# Settled coil steps (or reference epochs) seen so far, and how many the sequence has.
uint32 steps_seen
uint32 steps_expected
# Raw readings accepted and rejected (settling, non-finite, out of order) so far.
uint32 samples
uint32 samples_rejected
# Side-channel messages taken: temperatures (sensor and electronics) and scalar reference
# readings (what a replay waits for before it asks for the fit).
uint32 temperature_readings
uint32 scalar_readings
# Fraction of an equal-area grid of field directions that holds samples (0..1).
float64 coverage
# Samples kept per cell of that grid (48 cells: six bands uniform in z, south first, times
# eight azimuth sectors from -180 deg); empty before any sample. Filled in free mode, where the
# kept samples are the readings themselves (their directions seen from the running centre).
uint32[] coverage_cells
# Residual rms of the latest fit [T], 0 before any fit.
float64 running_residual
# 'waiting', 'accumulating', 'fitting', 'done' or 'error'.
string state
string message
