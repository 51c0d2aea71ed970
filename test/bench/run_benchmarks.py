#!/usr/bin/env python3
"""Run the benchmarks of magcal and write BENCHMARKS.md and BENCHMARKS.json (``make bench``).

Sections: 1 accuracy against the CRLB, 2 the seed's thin-shell bisection against
Gauss-Newton, 3 scaling with N against the memory-bandwidth floor, 4 peers on the same data,
5 the node (ingestion against a bare subscriber, loss at 1 kHz, service latency, bag
read + fit, session wall time). Each timing is the median of several repeats after a warm-up;
ratios are of figures measured in the same run.

Usage: ``python test/bench/run_benchmarks.py [--quick] [--only accuracy,peers,...]
[--render]`` (``--render`` rewrites BENCHMARKS.md from BENCHMARKS.json without measuring).
"""

from __future__ import annotations

import argparse
import datetime
import importlib
import json
import pathlib
import sys
import time
from typing import Any

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from bench import common, report  # noqa: E402

SECTIONS = ('accuracy', 'seed_method', 'scaling', 'peers', 'node', 'node_small', 'operation',
            'fleet', 'sessions')


#: Section name -> module of test/bench that measures it.
MODULES = {'accuracy': 'accuracy', 'seed_method': 'seed_method', 'scaling': 'scaling',
           'peers': 'peers', 'node': 'node_bench', 'node_small': 'node_bench',
           'operation': 'operation_bench', 'fleet': 'fleet_bench', 'sessions': 'node_bench'}


def _section(name: str):
    if name == 'node_small':
        return importlib.import_module('bench.node_bench').run_small
    if name == 'sessions':
        return importlib.import_module('bench.node_bench').run_sessions
    return importlib.import_module(f'bench.{MODULES[name]}').run


def main(argv: list[str] | None = None) -> int:
    """Measure the chosen sections, merge into BENCHMARKS.json, render BENCHMARKS.md."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true',
                        help='fewer draws, repeats and messages (a smoke run)')
    parser.add_argument('--only', default=','.join(SECTIONS),
                        help=f'comma-separated sections of {", ".join(SECTIONS)}')
    parser.add_argument('--render', action='store_true',
                        help='only rewrite BENCHMARKS.md from BENCHMARKS.json')
    parser.add_argument('--out', default=str(common.REPO_ROOT),
                        help='directory for BENCHMARKS.md and BENCHMARKS.json')
    args = parser.parse_args(argv)
    out_dir = pathlib.Path(args.out)
    json_path = out_dir / 'BENCHMARKS.json'
    figures: dict[str, Any] = {}
    if json_path.is_file():
        figures = json.loads(json_path.read_text())
    if not args.render:
        chosen = [s.strip() for s in args.only.split(',') if s.strip()]
        unknown = sorted(set(chosen) - set(SECTIONS))
        if unknown:
            parser.error(f'unknown sections {unknown}')
        figures['machine'] = common.machine()
        figures['quick'] = bool(args.quick)
        figures.setdefault('sections', {})
        started = time.perf_counter()
        for name in chosen:
            print(f'[bench] {name}', flush=True)
            t0 = time.perf_counter()
            result = _section(name)(quick=args.quick)
            result['seconds'] = time.perf_counter() - t0
            result['measured'] = datetime.datetime.now(datetime.timezone.utc).isoformat(
                timespec='seconds')
            figures['sections'][name] = result
            json_path.write_text(json.dumps(figures, indent=1, default=float) + '\n')
        figures['total_seconds'] = time.perf_counter() - started
        json_path.write_text(json.dumps(figures, indent=1, default=float) + '\n')
    (out_dir / 'BENCHMARKS.md').write_text(report.render(figures))
    copy = common.REPO_ROOT / 'bench-out'
    copy.mkdir(exist_ok=True)
    (copy / 'benchmarks.json').write_text(json_path.read_text())
    print(f'[bench] wrote {out_dir / "BENCHMARKS.md"} and {json_path}', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
