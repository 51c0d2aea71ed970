"""What a :class:`~magcal_node.calibrator.engine.CalibrationEngine` is told and answers (no ROS).

:class:`EngineSettings` holds the calibration node's parameters the engine reads (their
defaults are the node's); :class:`Status` and :class:`Health` are what ``~/status`` and
``/diagnostics`` carry, in plain numbers; :class:`Answer` is what ``~/get_calibration``
answers.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
from typing import Any, Optional

from ..calibration import CalibrationResult
from ..calibration.errors import MagcalError

#: Minimum number of settled steps before a fit is attempted, per method.
MIN_STEPS = {'vector': 6, 'scalar': 12, 'thin_shell_bisection': 12, 'orsted': 12, 'auto': 6}

#: What the readings are calibrated against (the ``reference`` parameter).
REFERENCES = ('vector', 'scalar', 'field', 'attitude')


@dataclasses.dataclass(frozen=True)
class EngineSettings:
    """The calibration node's parameters the engine reads (units in the names)."""

    model: str = 'linear12'
    method: str = 'auto'
    reference: str = 'vector'
    field_T: float = 0.0
    robust: bool = True
    min_steps: int = 0
    extra_settle_s: float = 0.0
    outlier_cut: float = 4.5
    min_readings_per_step: int = 3
    frame_id: str = ''
    autofit: bool = True
    fit_timeout_s: float = 120.0
    max_time_jump_s: float = 60.0
    reference_certificate: str = ''

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """Return the names of the settings (the node's parameters of the same names)."""
        return tuple(f.name for f in dataclasses.fields(cls))


@dataclasses.dataclass
class Status:
    """The calibration node's ``~/status``, field by field (magcal_msgs/CalibrationStatus)."""

    frame_id: str = ''
    steps_seen: int = 0
    steps_expected: int = 0
    samples: int = 0
    samples_rejected: int = 0
    temperature_readings: int = 0
    scalar_readings: int = 0
    coverage: float = 0.0
    coverage_cells: list = dataclasses.field(default_factory=list)
    running_residual: float = 0.0
    state: str = 'waiting'
    message: str = ''


@dataclasses.dataclass(frozen=True)
class Health:
    """What the node's ``/diagnostics`` status is made of."""

    state: str
    state_message: str
    steps_seen: int
    steps_expected: int
    coverage: float
    latest: Optional[CalibrationResult]
    in_use: Optional[CalibrationResult]
    in_use_age_s: Optional[float]
    correcting: bool
    frame_id: str


@dataclasses.dataclass(frozen=True)
class Answer:
    """The answer to ``~/get_calibration``: the fit it answers with, in use when it succeeded.

    ``message`` is the published form of ``result`` (the engine's ``to_message`` of it, e.g. a
    magcal_msgs/Calibration), None before any fit.
    """

    success: bool
    text: str
    result: Optional[CalibrationResult] = None
    message: Any = None


def plain_file_name(name: str) -> bool:
    """Whether ``name`` is a file name with no directory part (so it stays in output_dir)."""
    return bool(name) and name not in ('.', '..') and os.path.basename(name) == name \
        and '\0' not in name


class SaveRefused(MagcalError):
    """A save request the engine refuses (no calibration in use, a bad name): one line."""


def save_target(directory: os.PathLike | str, name: str) -> pathlib.Path:
    """Return ``directory/name``; SaveRefused for a name with a directory part or a link.

    Files are saved only in the node's output_dir, and a symbolic link there is not
    overwritten (it could point anywhere).
    """
    if not plain_file_name(name):
        raise SaveRefused(f'{name!r} is not a plain file name: files are saved only in '
                          "the node's output_dir")
    path = pathlib.Path(directory) / name
    if path.is_symlink():
        raise SaveRefused(f'{name!r} is a symbolic link in the output_dir: not '
                          'overwritten (files are saved only in the output_dir)')
    return path


class QuietLog:
    """A logger that says nothing (an engine's default): ``info``, ``warning``, ``error``."""

    def info(self, text: str) -> None:
        """Drop ``text``."""

    warning = error = info
