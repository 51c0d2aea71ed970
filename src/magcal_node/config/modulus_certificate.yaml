# The certificate of a field modulus given as the reference (`magcal calibrate --field`, a
# free-mode calibration node's field_T or IGRF-14 at its site), for
# `magcal fit|calibrate --reference-certificate` or the node's reference_certificate: its
# standard uncertainty (1-sigma, GUM Type B) in tesla. Not a ROS params file.
kind: modulus
# How well the modulus is known at the sensor [T]: for IGRF-14, the crustal field, the diurnal
# variation and the model's own error (typically 100 to 300 nT in open country; far more near
# a magnetic anomaly, in a building or beside a vehicle); for a value measured on site, its
# instrument's accuracy.
modulus_std_T: 2.0e-7
