# A reading of an absolute scalar magnetometer (Overhauser / proton precession class).

# Stamp of the reading; frame_id: the scalar sensor.
std_msgs/Header header
# Modulus of the magnetic flux density [T].
float64 field
# Variance of field [T^2]; 0 if unknown.
float64 variance
