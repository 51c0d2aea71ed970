"""The fleet's table: one row per log, written as Parquet (pyarrow) and CSV, and the changes.

Columns: ``vehicle``, ``time_s`` (the log's first stamp [s]), ``source``, ``hash`` (SHA-256 of
the content), ``success``, ``error`` (one line, empty on success), ``model``, ``method``,
``n_samples``, ``n_rejected``, ``residual_rms_T``, ``noise_floor_T``, ``heading_error_deg``
(a fit in operation's heading error after calibration), ``warning_codes`` (``;``-separated),
``changed`` (the parameters flagged against the vehicle's previous calibration, as
``name:sigma``), then each parameter and its 1-sigma as ``<name>`` and ``<name>_std``, in the
unit the Parquet field metadata ``unit`` (and ``changes.csv``) names, SI. Rows are sorted by
vehicle, time and source: each vehicle's history in order.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Optional, Sequence

from .history import Change

#: The fixed columns and their Arrow types (the parameter columns follow), with their units.
FIXED_COLUMNS = (('vehicle', 'string', ''), ('time_s', 'float64', 's'),
                 ('source', 'string', ''), ('hash', 'string', ''), ('success', 'bool_', ''),
                 ('error', 'string', ''), ('model', 'string', ''), ('method', 'string', ''),
                 ('n_samples', 'int64', ''), ('n_rejected', 'int64', ''),
                 ('residual_rms_T', 'float64', 'T'), ('noise_floor_T', 'float64', 'T'),
                 ('heading_error_deg', 'float64', 'deg'), ('warning_codes', 'string', ''),
                 ('changed', 'string', ''))
CHANGE_COLUMNS = ('vehicle', 'parameter', 'unit', 'time_s', 'source', 'previous_time_s',
                  'previous_source', 'value', 'previous_value', 'delta', 'combined_std',
                  'sigma')


def _order(row: dict[str, Any]) -> tuple:
    time_s = row['time_s']
    return (row['vehicle'], time_s is None, time_s or 0.0, row['source'])


def _heading_error(fit: dict[str, Any]) -> Optional[float]:
    operation = fit.get('operation') or {}
    value = operation.get('heading_error_after_deg') if isinstance(operation, dict) else None
    return None if value is None else float(value)


def table_rows(records: Sequence[dict[str, Any]], changes: Sequence[Change] = ()
               ) -> tuple[list[dict[str, Any]], dict[str, str]]:
    """Return (rows sorted by vehicle and time, unit of each parameter column)."""
    flagged: dict[str, list[str]] = {}
    for change in changes:
        flagged.setdefault(change.source, []).append(f'{change.parameter}:{change.sigma:.1f}')
    units: dict[str, str] = {}
    rows = []
    for record in records:
        fit = record.get('fit') or {}
        row: dict[str, Any] = {
            'vehicle': record.get('vehicle', ''), 'time_s': record.get('time_s'),
            'source': record['source'], 'hash': record.get('hash', ''),
            'success': bool(record.get('success')), 'error': record.get('error') or '',
            'model': fit.get('model', ''), 'method': fit.get('method', ''),
            'n_samples': fit.get('n_samples'), 'n_rejected': fit.get('n_rejected'),
            'residual_rms_T': fit.get('residual_rms_T'),
            'noise_floor_T': fit.get('noise_floor_T'),
            'heading_error_deg': _heading_error(fit),
            'warning_codes': ';'.join(fit.get('warning_codes', [])),
            'changed': ';'.join(flagged.get(record['source'], [])),
        }
        for name, value in fit.get('parameters', {}).items():
            units.setdefault(name, fit.get('parameter_units', {}).get(name, ''))
            row[name] = value
            row[f'{name}_std'] = fit.get('std', {}).get(name)
        rows.append(row)
    return sorted(rows, key=_order), units


def arrow_table(rows: Sequence[dict[str, Any]], units: dict[str, str]):
    """Return the rows as a ``pyarrow.Table`` (parameter units in the field metadata)."""
    import pyarrow as pa

    fields = [pa.field(name, getattr(pa, kind)(), metadata={'unit': unit} if unit else None)
              for name, kind, unit in FIXED_COLUMNS]
    for name, unit in units.items():
        for column in (name, f'{name}_std'):
            fields.append(pa.field(column, pa.float64(), metadata={'unit': unit}))
    schema = pa.schema(fields)
    columns = {f.name: [row.get(f.name) for row in rows] for f in schema}
    return pa.Table.from_pydict(columns, schema=schema)


def write_tables(out: str | os.PathLike, records: Sequence[dict[str, Any]],
                 changes: Sequence[Change]) -> list[Path]:
    """Write ``fleet.parquet``, ``fleet.csv`` and ``changes.csv`` in ``out``; return them."""
    import pyarrow as pa
    import pyarrow.csv as pa_csv
    import pyarrow.parquet as pq

    out = Path(out)
    rows, units = table_rows(records, changes)
    table = arrow_table(rows, units)
    written = [out / 'fleet.parquet', out / 'fleet.csv', out / 'changes.csv']
    pq.write_table(table, written[0])
    pa_csv.write_csv(table, written[1])
    change_rows = [change.to_dict() for change in changes]
    change_table = pa.Table.from_pydict(
        {name: [row[name] for row in change_rows] for name in CHANGE_COLUMNS},
        schema=pa.schema([(name, pa.float64() if name in (
            'time_s', 'previous_time_s', 'value', 'previous_value', 'delta', 'combined_std',
            'sigma') else pa.string()) for name in CHANGE_COLUMNS]))
    pa_csv.write_csv(change_table, written[2])
    return written
