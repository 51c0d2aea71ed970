"""The calibration engine's ``~/status`` of each mode, as a :class:`~.settings.Status` (no ROS).

Functions of what the engine holds, called with its lock held: :func:`coil` gives the step
accumulator's counts, :func:`free` and :func:`attitude` then fill in their mode's fields
(kept samples, the 48 coverage cells) and return the status line.
"""

from __future__ import annotations

from typing import Any, Optional

import numpy as np

from ..calibration.numerics.robust import coverage
from ..ingest.accumulator import StepAccumulator
from ..ingest.attitude_samples import AttitudeSamples, READY
from .free_mode import FreeSamples
from .settings import Status


def step_coverage(acc: StepAccumulator) -> float:
    """Return the fraction of the direction cells the steps' references cover."""
    return coverage(np.array([s.reference for s in acc.samples]).reshape(-1, 3))


def coil(acc: StepAccumulator, state: str, state_message: str,
         result: Optional[Any]) -> Status:
    """Return the status of the step accumulator: its steps, samples and reading counts."""
    counts = acc.counts
    return Status(
        frame_id=acc.frame_id, steps_seen=acc.steps_seen, steps_expected=acc.step_count,
        samples=counts.used, samples_rejected=counts.rejected,
        temperature_readings=counts.temperature, scalar_readings=counts.scalar,
        coverage=step_coverage(acc),
        running_residual=float(result.residual_rms) if result is not None else 0.0,
        state=state,
        message=(f'{state_message} (readings {counts.readings}: used '
                 f'{counts.used}, settling {counts.settling}, outliers '
                 f'{counts.outliers}, late {counts.stale}, before the sequence '
                 f'{counts.before_sequence}, other frame {counts.other_frame}, '
                 f'non-finite {counts.nonfinite}, duplicate {counts.duplicate}, '
                 f'time jump {counts.time_jump})'))


def free(out: Status, samples: FreeSamples, state_message: str) -> str:
    """Fill the free-mode fields of ``out``; return the status message."""
    cells = samples.samples.coverage_cells()
    out.coverage_cells = [int(c) for c in cells]
    out.coverage = float(np.count_nonzero(cells)) / len(cells)
    out.samples = len(samples.samples)
    out.samples_rejected = int(samples.samples.counts['fast'] + samples.other_frame
                               + samples.samples.counts['non_finite']
                               + samples.samples.counts['out_of_order'])
    out.scalar_readings = samples.scalar.count
    out.frame_id = samples.samples.frame_id
    turn = samples.missing_text()
    return (f'{state_message}; {samples.status_text()}; '
            + (f'next: {turn}' if turn else 'every direction has samples'))


def attitude(out: Status, samples: AttitudeSamples, state_message: str, result: Any,
             error: Optional[str]) -> str:
    """Fill the attitude-mode fields of ``out``; return the status message.

    ``error``: what is wrong with the mode's topics (None: nothing).
    """
    cells = samples.coverage_cells()
    out.coverage_cells = [int(c) for c in cells]
    out.coverage = float(np.count_nonzero(cells)) / len(cells)
    out.samples = samples.kept
    counts = samples.counts
    out.samples_rejected = int(counts['other_frame'] + counts['non_finite'] + counts['full'])
    out.frame_id = samples.frame_id
    text = f'{state_message}; {samples.status_text()}'
    if error is not None:
        return f'{text}; error: {error}'
    missing = samples.missing()
    guidance = samples.guidance(result, cells)
    if guidance:
        return f'{text}; next: {"; ".join(guidance)}'
    if missing is not None:
        return f'{text}; waiting: {missing}'
    return f'{text}; {READY}'
