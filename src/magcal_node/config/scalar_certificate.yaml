# A scalar (Overhauser-class) reference magnetometer's certificate for
# `magcal fit|session --reference-certificate`: standard uncertainties (1-sigma, GUM Type B)
# in tesla. Not a ROS params file.
kind: scalar
# Absolute accuracy of the modulus it reads [T].
accuracy_std_T: 1.0e-10
# Modulus difference between the scalar and the vector sensor positions (the gradient over
# their distance) [T].
gradient_std_T: 5.0e-10
# Noise of one reading, rms [T] (statistical: already in the fit's residual). Optional.
noise_T: 1.0e-10
