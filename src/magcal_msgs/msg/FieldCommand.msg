# A field vector commanded to a three-axis Helmholtz coil (or a platform attitude step).
# All quantities SI: tesla, seconds.

# Stamp: when this command became active (sim time in a simulated session).
# frame_id: the coil frame.
std_msgs/Header header

# Index of this step in the sequence, 0-based.
uint32 step_index
# Number of steps in the sequence.
uint32 step_count
# Commanded field at the sensor, in the coil frame [T].
geometry_msgs/Vector3 field
# False while the coil current is still settling after a change of command; readings taken
# while this is false must not be used for calibration.
bool settled
# Identifies one run of the sequence; it changes when the sequence is restarted.
uint32 sequence_id
