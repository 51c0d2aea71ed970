"""The calibration library: models, estimators, bounds and files (numpy and scipy only)."""

from .data import CalibrationData
from .errors import CalibrationFileError, InputDataError, MagcalError, UnitsError
from .fitting import cramer_rao_bound, default_parameter_names, fit
from .models import METHODS, MODELS
from .persistence import load_calibration, save_calibration
from .result import CalibrationResult
from .summary import format_summary

__all__ = [
    'CalibrationData', 'CalibrationFileError', 'CalibrationResult', 'InputDataError',
    'MagcalError', 'METHODS', 'MODELS', 'UnitsError', 'cramer_rao_bound',
    'default_parameter_names', 'fit', 'format_summary', 'load_calibration', 'save_calibration',
]
