"""One task of a fleet run: read and fit one log, and say how it went as a plain record.

The fit is the function ``magcal fit`` runs (``magcal_node.cli.fit.fit_file``), handed in by
the command, so a task's ``fit`` object is the object ``magcal fit --json`` prints for that
log, to the last digit. A task never raises: a log that cannot be read or fitted gives a
record with its one-line error.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import math
import time
from typing import Any, Callable, Mapping, Optional

from ..calibration.errors import MagcalError

#: The record's schema version (a stored record of another version is fitted again).
RECORD_VERSION = 1

FitFunction = Callable[[argparse.Namespace], Any]


def options_key(options: Mapping[str, Any]) -> str:
    """Return a short hash of the fit options: a stored result is reused only for the same."""
    text = json.dumps({k: options[k] for k in sorted(options)}, default=str, sort_keys=True)
    return hashlib.sha256(f'{RECORD_VERSION}:{text}'.encode()).hexdigest()[:16]


def one_line(text: str) -> str:
    """Return ``text`` on one line (a reader's message can hold a newline)."""
    return ' '.join(str(text).split()) or 'no message'


def first_stamp(data: Any) -> Optional[float]:
    """Return the first stamp [s] of the fitted samples, None when they carry no time."""
    times = getattr(data, 'time', None)
    if times is None or len(times) == 0:
        return None
    value = float(min(times))
    return value if math.isfinite(value) else None


def fit_log(path: str, options: Mapping[str, Any], fit: FitFunction) -> dict[str, Any]:
    """Read and fit the log at ``path`` with ``magcal fit``'s ``options``; return its record.

    The record: ``source`` (the path), ``success`` (the fit's), ``error`` (one line, None on
    success), ``time_s`` (the first stamp [s]), ``fit`` (the ``magcal fit --json`` object,
    None when the log could not be read or fitted), ``notes`` (what the fit says on stderr,
    which is captured: a worker's progress bars would draw over the run's progress line) and
    ``fit_s`` (the task's wall time [s]).
    """
    start = time.perf_counter()
    record: dict[str, Any] = {'source': path, 'success': False, 'error': None,
                              'time_s': None, 'fit': None}
    notes = io.StringIO()  # the fit's notes (e.g. the IGRF modulus), and no progress bars
    try:
        with contextlib.redirect_stderr(notes):
            outcome = fit(argparse.Namespace(**options, file=path, out=None, json=True))
        # What `magcal fit --json` prints, read back: plain types, NaN refused as there.
        record['fit'] = json.loads(json.dumps(outcome.json, allow_nan=False))
        record['time_s'] = first_stamp(outcome.data)
    except MagcalError as err:
        record['error'] = one_line(str(err))
    except Exception as err:  # noqa: BLE001 - one log's failure is its row, not the run's end
        record['error'] = one_line(f'internal error: {type(err).__name__}: {err}')
    else:
        record['success'] = bool(record['fit'].get('success'))
        if not record['success']:
            record['error'] = one_line(f'the fit failed: {record["fit"].get("message")}')
    record['notes'] = notes.getvalue().strip()
    record['fit_s'] = time.perf_counter() - start
    return record
