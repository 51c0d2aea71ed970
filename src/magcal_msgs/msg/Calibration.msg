# A fitted magnetometer calibration with its statistics.
# The calibrated field is  calibrated = matrix * (raw - offset), all in tesla.
# For time- and temperature-dependent models (orsted), matrix and offset are evaluated at the
# reference temperatures and epoch; the full model is in parameter_names/parameter_values.

# Stamp: time of the fit. frame_id: the sensor frame the raw readings came in.
std_msgs/Header header

# Inverse model: 'linear12', 'orsted' or 'orsted9' (static part of orsted only).
string model
# Estimator: 'vector', 'scalar', 'thin_shell_bisection' or 'orsted'.
string method

# Parameters of the model, named as in the model (e.g. M_xx, b_x; b0_1 .. St_3).
string[] parameter_names
float64[] parameter_values
# SI unit of each parameter ('T', '1', 'rad', 'T/degC', '1/s', ...).
string[] parameter_units
# Covariance of the parameters, row-major, len(parameter_names)^2 entries.
float64[] covariance
# Cramér-Rao lower bound of each parameter's standard deviation for this data set.
float64[] crlb_std

# calibrated = matrix * (raw - offset); matrix row-major, dimensionless; offset [T].
float64[9] matrix
float64[3] offset

# Reference temperatures [degC] and epoch [s] of the dependent terms (orsted models).
float64 reference_temperature_sensor
float64 reference_temperature_electronics
float64 reference_time
# The constant field modulus the fit was made against [T]; NaN when every sample had its own
# reference (the coil's vectors or the scalar magnetometer's readings).
float64 field

# Root mean square of the residuals [T].
float64 residual_rms
# The seed's sigma (eq. 2), sqrt(sum((|B_cal|^2 - |T|^2)^2) / (N - 1)) [T^2].
float64 sigma_eq2
# Noise floor the residual is compared with [T] (0 if unknown).
float64 noise_floor

uint32 samples_used
uint32 samples_rejected
uint32 iterations
float64 condition_number
# Fraction of an equal-area grid of field directions that holds samples (0..1).
float64 coverage
# Parameter combinations the data cannot determine, in words.
string[] unobservable
# Warnings that do not stop the fit (e.g. units look like microtesla read as tesla).
string[] warnings

# The uncertainty budget (GUM, JCGM 100), when the reference has a certificate; every array
# empty without one. budget_lines: the budget's lines (e.g. 'stat', 'model inadequacy',
# 'coil constant', 'reference accuracy'); budget_std: each parameter's standard uncertainty
# from each line, row-major, len(parameter_names) * len(budget_lines) entries, in the
# parameter's unit; combined_std and expanded_uncertainty: one per parameter, same unit;
# expanded_uncertainty = coverage_factor * combined_std (coverage_factor 0 without a budget).
string[] budget_lines
float64[] budget_std
float64[] combined_std
float64[] expanded_uncertainty
float64 coverage_factor
string[] budget_notes

bool success
string message
