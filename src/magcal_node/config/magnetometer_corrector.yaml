# Parameters of the magnetometer corrector, the defaults spelled out:
#   ros2 run magcal_node magnetometer_corrector --ros-args --params-file <this file>
# The wildcard applies them whatever the node's namespace. SI units; read once at start-up
# (~/load_calibration swaps the calibration file at run time).
/**/magnetometer_corrector:
  ros__parameters:
    # The calibration YAML to apply (written by `magcal session --out`, `magcal fit --out` or
    # ~/save_calibration). Required: the node does not start without a valid file.
    calibration_file: ''
    # sensor: apply b and K (M = R K), keep the readings' frame_id and axes.
    # reference: apply all of M and stamp the calibration's reference_frame_id (a vector fit).
    output_frame: sensor
    # Ørsted calibrations: a temperature older than this [s] (by message stamps) is stale,
    # and the reference temperature is used in its place.
    temperature_timeout_s: 5.0
    # The 1-sigma uncertainty [degC] of a stale or missing temperature about the reference
    # temperature; the covariance is widened by what it costs through the coefficients.
    temperature_std_C: 10.0
    # A fit in operation: an interference channel whose latest sample is older than this [s]
    # at the reading's stamp minus the term's delay is stale; the term's reference value is
    # used and the covariance widened. Each channel is its term's source, TOPIC:FIELD;
    # interference_sources gives one another, e.g. ['battery_state_current=/bat:current'].
    regressor_timeout_s: 1.0
    # Subscribe to magnetic_field, the temperatures and the interference channels with
    # reliable QoS instead of sensor-data QoS.
    reliable_input: false
    diagnostics_period_s: 1.0
