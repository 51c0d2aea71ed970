"""The calibration engine's fits and journal replay, as functions of what it holds (no ROS).

:func:`coil_job` and :func:`free_job` copy a fit's data under the engine's lock (or say what
it lacks), :func:`fit_steps` fits them and refuses what must not be put in use,
:func:`budget_keys` gives a fit its uncertainty budget from the reference's certificate, and
:func:`replay_journal` gives a journal's records back to the mode's samples.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Optional

from ..calibration import CalibrationResult, fit
from ..calibration.errors import MagcalError
from ..calibration.metrology.certificate import Certificate
from ..calibration.presentation.summary import format_budget
from ..ingest.accumulator import left_out_warnings, StepAccumulator
from ..ingest.attitude_messages import ATTITUDE_TYPES, AttitudeTypeError
from ..ingest.attitude_samples import AttitudeSamples
from ..ingest.certificate_file import budget_file_keys, budget_outputs
from ..ingest.journal import replay
from .free_mode import FreeSamples
from .settings import EngineSettings, MIN_STEPS


class FitFailed(MagcalError):
    """No calibration from this fit: the one-line reason (the last good one stays in use)."""


def coil_missing(acc: StepAccumulator, settings: EngineSettings, method: str,
                 topic: Callable[[str], str]) -> Optional[str]:
    """Say what is missing before a coil fit makes sense, or None when there is enough.

    ``topic(name)``: the resolved name of the node's topic ``name``.
    """
    needed = settings.min_steps or MIN_STEPS.get(method, 12)
    if acc.counts.readings == 0:
        return f'no magnetometer readings received yet on {topic("magnetic_field")}'
    if acc.sequence_id is None:
        return f'no coil field commands received yet on {topic("field_command")}'
    if settings.reference == 'scalar' and acc.counts.scalar == 0:
        return f'no scalar reference readings received yet on {topic("scalar_field")}'
    if acc.steps_seen < needed:
        expected = f' of {acc.step_count}' if acc.step_count else ''
        return (f'{acc.steps_seen}{expected} settled steps so far; the {method} fit needs '
                f'at least {needed}')
    return None


def fit_steps(job: Job, model: str, method: str, robust: bool, log: Any,
              min_readings_per_step: int) -> CalibrationResult:
    """Fit the data of ``job``; return the result with the warnings of the readings left out.

    FitFailed when the library cannot fit, or the readings are not in tesla.
    """
    try:
        result = fit(job.data, model=model, method=method, robust=robust, field=job.field)
    except MagcalError as err:
        raise FitFailed(str(err)) from err
    except Exception as err:  # noqa: BLE001 - a failed fit must not kill the node
        log.error(f'fit failed: {type(err).__name__}: {err}')
        raise FitFailed(f'internal error in the fit: {type(err).__name__}: {err}') from err
    units = [w for w, code in zip(result.warnings, result.warning_codes)
             if code == 'units_suspect']
    if units:
        # sensor_msgs/MagneticField is tesla by definition: a driver that publishes
        # microtesla or gauss in it is broken, and a calibration of it would be labelled
        # wrong; refuse it rather than put it in use.
        raise FitFailed(f'{units[0].split(":")[0]}: sensor_msgs/MagneticField carries tesla; '
                        "fix the driver's units (no calibration made)")
    for item in left_out_warnings(job.counts, job.jump, job.short, job.no_scalar,
                                  min_readings_per_step, job.data.frame_id,
                                  job.reference == 'scalar'):
        result.add_warning(item)
    return result


def budget_keys(result: CalibrationResult, certificate: Optional[Certificate], source: str,
                data, log: Any) -> Optional[dict]:
    """Return the file keys of the budget of ``result`` (logged), or None without one.

    A certificate that does not fit the fit (a coil's for a modulus fit) is a warning of
    the result, not a failed fit.
    """
    if certificate is None or not result.success:
        return None
    try:
        budget, keys = budget_outputs(result, certificate, source, data=data)
    except MagcalError as err:
        result.warnings.append(f'no uncertainty budget: {err}')
        return None
    if budget is None:
        return None
    for line in format_budget(result, budget):
        log.info(f'budget: {line}')
    return budget_file_keys(budget, keys)


@dataclasses.dataclass
class Job:
    """A fit's data as copied under the engine's lock, or what it misses (``missing``)."""

    missing: Optional[str]
    data: Any = None
    field: Optional[float] = None
    reference: str = 'vector'
    counts: Any = None
    jump: Optional[tuple] = None
    short: list = dataclasses.field(default_factory=list)
    no_scalar: list = dataclasses.field(default_factory=list)


def coil_job(acc: StepAccumulator, settings: EngineSettings, method: str,
             topic: Callable[[str], str]) -> Job:
    """Return the coil fit's job: the steps' data against the reference (lock held)."""
    missing = coil_missing(acc, settings, method, topic)
    reference = settings.reference
    field = settings.field_T if reference == 'field' else None
    if missing is None and reference == 'field' and not field:
        missing = "reference 'field' needs the parameter field_T (the modulus, T)"
    data = None
    if missing is None:
        try:
            data = acc.to_calibration_data('scalar' if reference == 'scalar' else 'vector')
            if reference == 'field':
                data = dataclasses.replace(data, reference_vector=None)
        except MagcalError as err:
            missing = str(err)
    return Job(missing, data, field, reference, dataclasses.replace(acc.counts),
               acc.first_time_jump, list(acc.steps_short), list(acc.steps_without_scalar))


def free_job(free: FreeSamples, acc: StepAccumulator) -> Job:
    """Return the free-mode fit's job: the kept samples against the modulus (lock held)."""
    missing = free.missing()
    data = None
    if missing is None:
        try:
            data = free.data()
        except MagcalError as err:
            missing = str(err)
    reference = free.reference
    return Job(missing, data, reference.field_T,
               'scalar' if reference.kind == 'scalar' else 'field',
               dataclasses.replace(acc.counts))


def journal_header(acc: StepAccumulator, frame_id: str, node_name: str) -> dict:
    """Return the header of a journal of ``acc`` (its options) written by ``node_name``."""
    return {'extra_settle_s': acc.extra_settle_s, 'outlier_cut': acc.outlier_cut,
            'min_readings_per_step': acc.min_readings_per_step, 'frame_id': frame_id,
            'node': node_name}


def replay_journal(records, acc: StepAccumulator, free: Optional[FreeSamples],
                   attitude: Optional[AttitudeSamples]) -> tuple[int, str]:
    """Give a journal's records to the mode's samples; return (readings, what is kept)."""
    if attitude is not None:
        attitude.replay(records)
        return attitude.readings, 'its attitude and channels'
    for _ in replay(records, acc if free is None else free):
        pass
    if free is not None:
        return free.readings, f'{len(free.samples)} samples kept'
    return acc.counts.readings, f'{acc.steps_seen} steps'


def attitude_snapshot(samples: AttitudeSamples, error: Optional[str],
                      waiting_for: Optional[str]) -> AttitudeSamples:
    """Return a copy of the attitude mode's buffers to fit (lock held).

    AttitudeTypeError when the node found its topics wrong (``error``), or readings came
    while the attitude topic ``waiting_for`` has no known type yet and no attitude is held
    (a node resumed from its journal holds its attitudes before it sees the topic again).
    """
    if error is not None:
        raise AttitudeTypeError(error)
    if waiting_for is not None and samples.readings and samples.attitudes < 2:
        raise AttitudeTypeError(f'no attitude topic {waiting_for} on the graph yet (attitude '
                                f'types: {", ".join(ATTITUDE_TYPES)})')
    return samples.snapshot()


def journal_opened(path: str, resumed, readings: int, kept: str) -> str:
    """Return the line that says what a journal resumed (its records, readings, what is kept)."""
    torn = (f'; dropped {resumed.dropped_bytes} bytes of a frame cut short'
            if resumed.dropped_bytes else '')
    return (f'resumed from journal {path}: {len(resumed.records)} records, '
            f'{readings} readings, {kept}{torn}')
