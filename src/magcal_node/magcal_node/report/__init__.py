"""The calibration report: PNG figures of a calibration and one self-contained HTML page.

Pure (numpy and matplotlib's object-oriented API on the Agg canvas; no pyplot state, no ROS).
Everything is computed from a :class:`~magcal_node.calibration.CalibrationData` and the
:class:`~magcal_node.calibration.CalibrationResult` applied to it:

* ``sphere.png``: raw and calibrated samples, three orthogonal projections and a 3-D view;
* ``modulus.png``: the field modulus of each sample before and after calibration;
* ``residual_histogram.png``: the residuals against a normal curve of the noise floor;
* ``residual_time.png``, ``residual_temperature_sensor.png``,
  ``residual_temperature_electronics.png``: the residuals against time and the two
  temperatures, each only when the data has that column (the page says so otherwise);
* ``coverage.png``: the 48 equal-area direction cells of the fit as a latitude/longitude map
  with the hit count of each;
* ``correlation.png``: the parameter correlation matrix from the fit's covariance.

Residuals are those the fit minimises: for a vector fit (reference vectors) the components of
``calibrated - reference`` [T], otherwise the modulus error ``|calibrated| - F`` [T]. Plots
show fields in uT and residuals in nT. :func:`write_report` writes every file atomically
(temporary file and rename) into one folder; :func:`build_report` makes the figures and the
page in memory.
"""

from .analysis import (coefficient_rows, compute_residuals, correlation_matrix,
                       offset_field_equivalent, ReportError, Residuals)
from .figures import (figure_correlation, figure_coverage, figure_modulus,
                      figure_residual_against, figure_residual_histogram, figure_sphere)
from .page import build_report, check_output_dir, prepare_output_dir, Report, write_report

__all__ = [
    'Report', 'ReportError', 'Residuals', 'build_report', 'check_output_dir',
    'coefficient_rows', 'compute_residuals', 'correlation_matrix', 'figure_correlation',
    'figure_coverage', 'figure_modulus', 'figure_residual_against',
    'figure_residual_histogram', 'figure_sphere', 'offset_field_equivalent',
    'prepare_output_dir', 'write_report',
]
