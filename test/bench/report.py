"""Render BENCHMARKS.md from the figures of BENCHMARKS.json (one table per section)."""

from __future__ import annotations

import math
from typing import Any

from . import report_speed

#: Relative difference of sigma (eq. 2) counted as equal (its own sampling error over 200
#: samples is about 1/sqrt(2 N) = 5 %).
SIGMA_EQUAL = 1e-3
#: Peak memory / input size read as "a small multiple".
MEMORY_MULTIPLE = 5.0

TARGETS = {
    'accuracy': 'parameter rms / CRLB <= 1.1 clean (the hard-iron sensor included), '
                '<= 1.3 with 2 % outliers',
    'seed_method': 'Gauss-Newton >= 100x faster than thin_shell_bisection at equal or lower '
                   'sigma (eq. 2)',
    'scaling': 'fit of 10^6 samples within 20x the bare numpy pass; peak memory a small '
               'multiple of the input',
    'peers': 'held-out residual no worse than the best peer on every data set, >= 10x better '
             'than every peer with outliers',
    'node': ('node ingestion >= 90 % of the bare subscriber, subscriber-limited; zero loss '
             'at 1 kHz, coil steps and free mode'),
    'operation': ('a one-hour 100 Hz log (360 000 readings, attitude 100 Hz, current 10 Hz) '
                  'read and fitted in operation in <= 10 s, memory <= 5x its input'),
}


def _f(value: Any, fmt: str = '.3g') -> str:
    if value is None:
        return '-'
    if isinstance(value, float) and not math.isfinite(value):
        return 'inf' if value > 0 else 'nan'
    return format(value, fmt)


def _verdict(ok: bool) -> str:
    return '**met**' if ok else '**missed**'


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
    lines += ['| ' + ' | '.join(row) + ' |' for row in rows]
    return lines + ['']


def _machine(fig: dict[str, Any]) -> list[str]:
    m = fig.get('machine', {})
    env = ', '.join(f'{k}={v}' for k, v in m.get('openblas_env', {}).items()) or 'none set'
    load = ', '.join(f'{v:.1f}' for v in m.get('load_average', []))
    return [
        '## Machine', '',
        f"- CPU: {m.get('cpu')} ({m.get('cores')} cores), {m.get('memory_gb')} GB, "
        f"Linux {m.get('kernel')}",
        f"- Python {m.get('python')}, numpy {m.get('numpy')}, scipy {m.get('scipy')}; BLAS: "
        f"{m.get('blas')}; OPENBLAS_* environment: {env}",
        f'- Load average when the latest run started: {load} (the machine is shared: absolute '
        'times are noisy, ratios are of figures measured side by side in the same run; each '
        'section carries the date it was measured, and sections not re-run keep their figures '
        'from a run on a differently loaded machine)',
        f"- Whole run: {_f(fig.get('total_seconds', math.nan), '.0f')} s"
        + (' (quick mode: fewer draws and repeats)' if fig.get('quick') else ''), '']


def _sigma_range(row: dict[str, Any]) -> str:
    """Return 'min-max ±error' of a row's reported sigma / CRLB ('-' if not measured)."""
    if 'sigma_over_crlb_min' not in row:
        return '-'
    return (f"{_f(row['sigma_over_crlb_min'], '.3f')}-{_f(row['sigma_over_crlb_max'], '.3f')}"
            f" ±{_f(row.get('sigma_sampling_error', math.nan), '.3f')}")


def _accuracy(sec: dict[str, Any]) -> list[str]:
    rows, ok, missed = [], True, []
    for r in sec['rows']:
        target = r.get('target')
        ratio = r.get('ratio_max', math.nan)
        if target is not None:
            ok = ok and ratio <= target
            if not ratio <= target:
                missed.append(f"{r['estimator']} {r['scenario']} {_f(ratio, '.2f')}")
        met = '-' if target is None else ('yes' if ratio <= target else 'no')
        rows.append([r['estimator'], r['scenario'], str(r['runs'] - r['failures']),
                     str(r['failures']), _f(ratio, '.3f'),
                     _f(r.get('ratio_median', math.nan), '.3f'),
                     f"±{_f(r.get('ratio_sampling_error', math.nan), '.2f')}",
                     _sigma_range(r), _f(r.get('residual_over_floor', math.nan), '.3f'),
                     _f(target), met])
    lines = ['## 1. Accuracy against the physical limit', '',
             "Monte Carlo over noise draws on the tests' design: 200 near-uniform directions at "
             '50 uT, '
             '1 nT white noise per raw axis, the realistic truths of the calibration tests '
             '(half sphere: 200 directions of the upper hemisphere). Hard-iron MEMS: the same '
             'directions, the linear part of config/sensor_mems_hard_iron.yaml (offsets 32/-24/38 '
             'uT, gains 0.915-1.082, about 1 deg of skew, 2-5 deg of mounting) with its 0.3 uT '
             'noise, noise estimated, default (robust) fit; the Ørsted row has no hard-iron '
             "variant (its truth is the tests' fluxgate). rms over the draws of each "
             "parameter's error / its Cramér-Rao bound for the same design (max and median over "
             "the parameters), the fit's reported sigma / CRLB (mean over the draws; min-max "
             'over the parameters, ± the largest sampling error of those means), and the mean of '
             'residual rms / noise floor. The reported sigma is the covariance scaled by the '
             "fit's own residual, so it follows residual/floor even where the noise is given. "
             'Outliers: 2 % of the '
             'samples kicked by 200 nT, noise estimated, robust fit. thin_shell_bisection is '
             'scored on the nine observable parameters (its matrix mapped to the QR gauge) '
             'against the scalar bound, its reported sigma on the three offsets only (its '
             'covariance is in the 12-term minimum-norm gauge). Draws per estimator: 400 for the '
             'linear12 estimators (as '
             'the tests), 100 for the 24-term Ørsted fit (tests: 300) and the bisection, to '
             'keep `make bench` short; the ± column is the sampling error of an rms over that '
             'many draws.', '',
             f"Target: {TARGETS['accuracy']} -> {_verdict(ok)}"
             + (f" (missed by: {'; '.join(missed)}; met by the other rows)" if missed else ''),
             '']
    lines += _table(['estimator', 'scenario', 'fits', 'failed', 'rms/CRLB max',
                     'rms/CRLB median', 'sampling', 'reported sigma/CRLB', 'residual/floor',
                     'target', 'met'], rows)
    return lines


def _seed(sec: dict[str, Any]) -> list[str]:
    rows_in = sec['rows']
    ts = rows_in['thin_shell_bisection']
    rows = []
    for label, r in rows_in.items():
        rows.append([label, _f(r['median_s'] * 1e3, '.2f'), str(r['evaluations']),
                     str(r['iterations']), _f(r['sigma_eq2_T2'], '.4e'),
                     _f(r.get('speedup_vs_thin_shell'), '.0f') if label != 'thin_shell_bisection'
                     else '1', _f(r.get('sigma_ratio_vs_thin_shell'), '.3f')
                     if label != 'thin_shell_bisection' else '1'])
    rows = [row[:6] + [row[6] if row[6] == '1' else
                       _f(rows_in[row[0]]['sigma_ratio_vs_thin_shell'], '.5f')] for row in rows]
    gn = rows_in['scalar (Gauss-Newton, robust)']
    speed_ok = gn['speedup_vs_thin_shell'] >= 100
    sigma_ok = gn['sigma_ratio_vs_thin_shell'] <= 1.0 + SIGMA_EQUAL
    gn_plain = rows_in['scalar (Gauss-Newton, not robust)']
    lines = ["## 2. The seed's method against Gauss-Newton", '',
             "Same data for both: the tests' 200 directions, 50 uT, 1 nT noise. Time: median of "
             "a whole `fit` call; evaluations: the bisection's cost evaluations "
             '(`result.evaluations`), for Gauss-Newton the residual-vector evaluations; '
             'sigma: seed eq. 2 [T^2] of the final parameters.', '',
             f"Target: {TARGETS['seed_method']} -> speed {_verdict(speed_ok)} "
             f"({_f(gn['speedup_vs_thin_shell'], '.0f')}x), sigma {_verdict(sigma_ok)} "
             f"(robust GN sigma / thin-shell sigma = {gn['sigma_ratio_vs_thin_shell']:.5f}; "
             f"not robust: {gn_plain['sigma_ratio_vs_thin_shell']:.5f}; equal means within "
             f'{SIGMA_EQUAL:.1%}).', '']
    lines += _table(['method', 'median ms', 'evaluations', 'passes / iterations',
                     'sigma eq. 2', 'speed-up', 'sigma / thin shell'], rows)
    lines += ['Why sigma can differ: the bisection minimizes eq. 2 itself, '
              '`sum (|x~|^2 - F^2)^2`, over all 12 terms; Gauss-Newton minimizes the '
              'maximum-likelihood cost, the noise-weighted `sum ((|M(x-b)| - F) / g)^2`, which '
              'is what reaches the CRLB (section 1); the robust fit finds outliers with Huber '
              'weights and then refits the inliers plainly, so on these clean data it is the '
              "plain fit. On eq. 2's own scale the bisection can end a little lower; that is a "
              'difference of cost functions, not of convergence '
              f"(thin-shell: {ts['evaluations']} evaluations, sigma {ts['sigma_eq2_T2']:.4e}).",
              '',
              report_speed.seed_time(gn, ts),
              '']
    return lines


def _scaling(sec: dict[str, Any]) -> list[str]:
    rows = []
    last = sec['rows'][-1]
    for r in sec['rows']:
        rows.append([f"{r['n']:,}", _f(r['fit_median_s'] * 1e3, '.2f'),
                     _f(r['pass_median_s'] * 1e3, '.3f'), _f(r['ratio_fit_over_pass'], '.1f'),
                     _f(r['sum_median_s'] * 1e3, '.3f'), _f(r['ratio_fit_over_sum'], '.0f'),
                     _f(r['tracemalloc_peak_bytes'] / 1e6, '.1f'),
                     _f(r.get('scratch_kept_bytes', math.nan) / 1e6, '.1f'),
                     _f(r['peak_over_input'], '.1f'), _f(r['peak_bytes_per_sample'], '.0f'),
                     _f(r['maxrss_growth_bytes'] / 1e6, '.1f'), str(r['iterations'])])
    ok_time = last['ratio_fit_over_pass'] <= 20.0
    ok_mem = last['peak_over_input'] <= MEMORY_MULTIPLE
    lines = ['## 3. Scaling with N', '',
             'Robust scalar fit (`fit(data, field=50uT)`) of N directions uniform on the sphere '
             "(the tests' truth, 1 nT noise), each N in a subprocess of its own. Floor: one bare "
             "numpy pass over the same (N, 3) array, `np.einsum('ij,ij->i', raw, raw)` (reads "
             'every element once, writes one number per sample); `raw.sum()` (read only, no '
             'output) for reference. Peak: tracemalloc peak of one fit (numpy allocations) plus '
             'the scratch it reuses from the fits before it (calibration/scratch.py, kept '
             'per thread: the kept MB column); maxrss growth over the timed fits.', '',
             f"Target: {TARGETS['scaling']} -> time {_verdict(ok_time)} "
             f"({_f(last['ratio_fit_over_pass'], '.1f')}x the einsum pass at N = "
             f"{last['n']:,}), memory {_verdict(ok_mem)} "
             f"({_f(last['peak_over_input'], '.1f')}x the {last['input_bytes'] / 1e6:.0f} MB "
             f'input; "small multiple" read as <= {MEMORY_MULTIPLE:.0f}x).', '']
    lines += _table(['N', 'fit ms', 'einsum pass ms', 'fit / pass', 'sum ms', 'fit / sum',
                     'peak MB', 'kept MB', 'peak / input', 'peak B/sample', 'maxrss growth MB',
                     'iterations'], rows)
    if not ok_time:
        lines += [report_speed.scaling_why(), '']
    return lines


def _peers(sec: dict[str, Any]) -> list[str]:
    methods = sec['methods']
    by_set: dict[str, dict[str, dict[str, Any]]] = {}
    for r in sec['rows']:
        by_set.setdefault(r['dataset'], {})[r['method']] = r
    rows, not_worse, outlier_ok, notes = [], True, True, []
    worse, worse_1pc, outlier_ratios = [], [], []
    for name, group in by_set.items():
        cells = [name, str(next(iter(group.values()))['n'])]
        ours = group[methods[0]].get('held_out_ppm', math.inf)
        peers = [group[m].get('held_out_ppm', math.inf) for m in methods[1:]]
        best = min(peers)
        for m in methods:
            r = group[m]
            if 'error' in r:
                cells.append('failed')
                notes.append(f"{name}, {m}: {r['error']}")
                continue
            text = _f(r['held_out_ppm'], '.1f')
            if r.get('folds_failed'):
                text += f" ({len(r['folds_failed'])} of {r['n']} folds failed)"
                notes.append(f'{name}, {m}: ' + '; '.join(r['folds_failed']))
            cells.append(text)
        for m in methods:
            cells.append(_f(group[m].get('offset_error_nT'), '.3g'))
        for m in methods:
            t = group[m].get('time_median_s')
            cells.append(_f(None if t is None else t * 1e3, '.2f'))
        ratio = best / ours if ours > 0 else math.nan
        cells.append(_f(ratio, '.2f'))
        rows.append(cells)
        not_worse = not_worse and ours <= best * (1 + 1e-9)
        if not ours <= best * (1 + 1e-9):
            worse.append(name)
        if not ours <= best * 1.01:
            worse_1pc.append(f'{name} ({_f(ours / best, ".3f")}x the best peer)')
        if 'outlier' in name:
            outlier_ok = outlier_ok and ratio >= 10.0
            outlier_ratios.append(f'{name}: {_f(ratio, ".2f")}x')
    short = ['ours', 'mag-cal', 'LM']
    header = (['data set', 'N'] + [f'{s} ppm' for s in short]
              + [f'{s} offset err nT' for s in short] + [f'{s} ms' for s in short]
              + ['best peer / ours'])
    lines = ['## 4. Peers on the same data', '',
             'Methods: this library (`fit(data, field=50uT)`, robust scalar), '
             f'`{sec.get("peers_installed", "circuitpython-mag-cal")}` (`mag_cal.Sensor.'
             'fit_ellipsoid`, installed by the runner into build/bench-peers with `pip '
             '--target --no-deps`: it needs only numpy and scipy on CPython), and an independent '
             'sphere-then-ellipsoid Levenberg-Marquardt fit written from the published '
             'description of the PX4/ArduPilot compass calibration (test/bench/'
             'lm_ellipsoid.py: offsets + radius, then offsets, 3 diagonal and 3 off-diagonal '
             'terms with the sphere radius; MINPACK LM; fitness/radius/term checks).', '',
             'Scoring, the same for all: fit on the training samples; scale the calibrated '
             'moduli by one factor so their training median is F = 50 uT (the peers calibrate '
             'to an arbitrary radius); score = rms of `|B_cal| - F` over held-out samples in '
             'ppm of F (every other sample held out; the 24-shot instruments leave-one-out). '
             'Offset error: |b - b_true| where there is a truth. Time: median fit of the '
             'training set. Outliers are in the training half only (the held-out half is '
             'clean). Synthetic MEMS: 1000 directions, 5 % scale / 2 % cross-axis errors, '
             '~14 uT offsets, 50 nT noise (1000 ppm), outliers 5 uT kicks. Real data (no truth: '
             'residual only): QMC5883L handheld (counts) and the nine 24-shot cave-survey '
             'instruments.', '',
             f"Target: {TARGETS['peers']} -> no worse than the best peer {_verdict(not_worse)} "
             f'(strictly worse on {len(worse)} of {len(by_set)} sets; worse by more than 1 % '
             f"on {len(worse_1pc)}{': ' + '; '.join(worse_1pc) if worse_1pc else ''}), "
             f"10x with outliers {_verdict(outlier_ok)} ({'; '.join(outlier_ratios)}).", '']
    lines += _table(header, rows)
    if notes:
        lines += ['Failures:', ''] + [f'- {n}' for n in notes] + ['']
    lines += ['Reading the table: where the data are clean, every method reaches the noise (the '
              'held-out residual is the noise of the held-out samples, 1000 ppm for the MEMS '
              'sets, 20 ppm for the fluxgate one), so "no worse" can only be a tie within a '
              'fraction of a percent; a residual that is the noise cannot be 10x better than a '
              "peer's unless the peer's error is 10x the noise. With outliers the peers' "
              'residuals grow by their bias (and their offsets move by far more: the offset '
              'column), ours stays at the noise.', '']
    lines += report_speed.peers_time(by_set, methods)
    return lines


def _node(sec: dict[str, Any]) -> list[str]:
    bare, ing = sec.get('bare', {}), sec.get('ingestion', {})
    after = sec.get('bare_after', {})
    loss, lat = sec.get('loss', {}), sec.get('latency', {})
    bag, session = sec.get('bag', {}), sec.get('session', {})
    ratio = sec.get('ingestion_ratio', math.nan)
    # a rate its publisher may have set is no measurement of the receiver (issue 14)
    limited = sec.get('publisher_limited', True)
    ok_rate = ratio >= 0.9 and not limited
    ok_loss = loss.get('lost', 1) == 0
    pub_b, pub_n = bare.get('publisher', {}), ing.get('publisher', {})
    late_s = loss.get('publisher', {}).get('max_lateness_s', math.nan)
    late_ms = _f(late_s * 1e3, '.1f')
    pacing = ('' if not late_s > 0.1 else
              f' (but the publisher could not hold 1 kHz: it fell up to {late_s:.1f} s '
              'behind, which is the reliable KEEP_ALL writer waiting for a reader slower '
              'than 1 kHz (flow control; a machine stall would look the same): nothing was '
              'lost, but the node did not keep up in real time, and a sensor that cannot '
              'be made to wait would not get this guarantee)')
    rows = [
        ['bare rclpy subscriber: ingestion rate', f"{_f(bare.get('rate'), '.0f')} msg/s",
         f"{bare.get('received', '-')} received; publisher {_f(pub_b.get('publish_rate'), '.0f')}"
         f" msg/s, {pub_b.get('publish_retries', 0)} retries"],
        ['calibration node: ingestion rate', f"{_f(ing.get('rate'), '.0f')} msg/s",
         f"{ing.get('accounted', '-')} of {ing.get('expected', '-')} accounted; publisher "
         f"{_f(pub_n.get('publish_rate'), '.0f')} msg/s, {pub_n.get('publish_retries', 0)} "
         'retries'],
        ['bare rclpy subscriber again, after the node', f"{_f(after.get('rate'), '.0f')} msg/s",
         f"{after.get('received', '-')} received; mean of both bare runs "
         f"{_f(sec.get('bare_mean_rate'), '.0f')} msg/s"],
        ['node / mean bare (target >= 0.9)', _f(ratio, '.2f'),
         ('**publisher-limited**: a publisher ran at less than 1.5x its receiver, so this is '
          'no measurement' if limited else
          'every publisher ran at >= 1.5x its receiver (subscriber-limited); '
          + _verdict(ok_rate))],
        ['end to end (publish start to last accounted): bare, node',
         f"{_f(bare.get('end_to_end_rate'), '.0f')}, {_f(ing.get('end_to_end_rate'), '.0f')} "
         'msg/s', ''],
        [f"loss at 1 kHz for {_f(loss.get('seconds'), '.0f')} s (target 0)",
         str(loss.get('lost', '-')),
         f"{loss.get('accounted', '-')} of {loss.get('published', '-')} accounted; publisher "
         f'max lateness {late_ms} ms; {_verdict(ok_loss)}' + pacing],
    ]
    events = sec.get('bare_events', {})
    if events:
        rows.append(["bare subscriber on rclpy's EventsExecutor (diagnostic)",
                     f"{_f(events.get('rate'), '.0f')} msg/s",
                     f"{events.get('received', '-')} received; publisher "
                     f"{_f(events.get('publisher', {}).get('publish_rate'), '.0f')} msg/s"])
    free = sec.get('free_loss', {})
    if free:
        ok_free = free.get('lost', 1) == 0
        late = free.get('publisher', {}).get('max_lateness_s', math.nan) * 1e3
        fit_ms = free.get('fit_s', math.nan) * 1e3
        rows.append([f"free mode: loss at 1 kHz for {_f(free.get('seconds'), '.0f')} s "
                     '(target 0)', str(free.get('lost', '-')),
                     f"{free.get('counted', '-')} of {free.get('published', '-')} counted; "
                     'publisher max lateness '
                     f"{_f(late, '.1f')} ms; refit after it {_f(fit_ms, '.0f')} ms, "
                     f"success {free.get('fit_success')}; {_verdict(ok_free)}"])
    for entry in sec.get('free_fit', []):
        rows.append([f"free mode: fit of {entry['kept']} kept samples (bands {entry['bands']}, "
                     f"capacity {entry['capacity']})",
                     f"{_f(entry['fit_median_s'] * 1e3, '.1f')} ms",
                     f"median of 5, in process; success {entry['success']}"])
    for key in ('refit', 'cached'):
        entry = lat.get(key, {})
        ms = _f(entry.get('median_s', math.nan) * 1e3, '.1f')
        label = (f"`~/get_calibration` ({key}) with {lat.get('accumulated_readings', '-')} "
                 'readings accumulated')
        if 'calls' not in entry:             # measured before the harness kept one client
            rows.append([label, f'{ms} ms', 'median of 5 after a warm-up, a new client per '
                         f"call; success {entry.get('success')}"])
            continue
        p99 = entry['p99_s'] * 1e3
        detail = (f"median of {entry['calls']} calls through one client after a warm-up, "
                  f"idle; success {entry.get('success')}")
        if key == 'cached':
            label += ' (target median <= 10 ms, p99 <= 50 ms)'
            detail += '; ' + _verdict(entry['median_s'] <= 0.010 and p99 <= 50.0)
        rows.append([label, f"{ms} ms (p99 {_f(p99, '.1f')} ms)", detail])
    if bag.get('available'):
        rows.append(['offline bag read + fit (`ingest.sources.load_bag` + `fit`)',
                     f"{_f(bag['readings_per_s'], '.0f')} readings/s",
                     f"{bag['readings']} readings ({bag['messages']} messages, "
                     f"{_f(bag['messages_per_s'], '.0f')} msg/s); read alone "
                     f"{_f(bag['read_median_s'], '.2f')} s, read + fit "
                     f"{_f(bag['median_s'], '.2f')} s"])
    else:
        rows.append(['offline bag read + fit', 'not measured', bag.get('reason', '')])
    rows.append(['default `./magcal session` wall time', f"{_f(session.get('wall_s'), '.1f')} s",
                 f"one run; CPU {_f(session.get('cpu_s'), '.0f')} s (the CLI and its nodes, "
                 f"user + system); exit {session.get('exit')}, success "
                 f"{session.get('success')}, residual "
                 f"{_f((session.get('residual_rms_T') or math.nan) * 1e9, '.3g')} nT"])
    lines = ['## 5. The node', '',
             'Processes: publisher (test/bench/ros_peers/flood_publisher.py) and receiver '
             'separate, on a ROS domain of their own, localhost discovery. Readings: 1e5 '
             'in 100 coil steps, serialized before the clock starts and published flat out '
             '(`publish_raw`) by a reliable KEEP_LAST writer as deep as the run into a '
             'reliable KEEP_LAST depth-1e5 reader, so that the writer never waits for the '
             'reader. A receiver rate counts only when its publisher ran at >= 1.5x it '
             '(else the row says publisher-limited). Bare subscriber (run before and after '
             'the node; the ratio is against their mean): counts in its callback, spun by '
             'one SingleThreadedExecutor, as the node is; arrivals between its first and '
             'last message. Node: readings accounted for in `~/status` (samples + '
             'samples_rejected; the node reports them every 0.5 s, in whole steps of 1000) '
             'between its first status with readings and its first with all, over the status '
             'stamps. Free mode: the node with `steps:=free`, a sensor turning through every '
             'direction at 1 kHz; readings counted in its status.', '',
             f"Target: {TARGETS['node']} -> ingestion "
             + ('**publisher-limited** (no measurement)' if limited else _verdict(ok_rate))
             + f', loss {_verdict(ok_loss)}, free-mode loss '
             f"{_verdict(free.get('lost', 1) == 0) if free else 'not measured'}.", '']
    lines += _table(['what', 'figure', 'detail'], rows)
    return lines


def _node_small(sec: dict[str, Any]) -> list[str]:
    rows = [['bare subscriber (before, after)',
             f"{_f(sec['bare'].get('rate'), '.0f')}, {_f(sec['bare_after'].get('rate'), '.0f')}"
             ' msg/s', '']]
    for steps in (100, 20):
        entry = sec.get(f'node_{steps}_steps', {})
        rows.append([f"node, {entry.get('per_step', '-')} readings per step",
                     f"{_f(entry.get('rate'), '.0f')} msg/s",
                     f"ratio to the mean bare rate {_f(entry.get('ratio'), '.2f')}; "
                     'publisher retries '
                     f"{entry.get('publisher', {}).get('publish_retries', '-')}"])
    return ['### Ingestion with fewer messages in flight', '',
            f"Diagnostic run: {sec.get('count')} readings (a fifth of the main run), with 200 "
            'and with 1000 readings per coil step, against the bare subscriber run before and '
            f"after (measured {sec.get('measured', '?')}).", ''] + _table(
                ['what', 'figure', 'detail'], rows)


def _operation(sec: dict[str, Any]) -> list[str]:
    """Section 6: the one-hour vehicle log read and fitted (test/bench/operation_bench.py)."""
    if 'error' in sec:
        return ['## 6. Calibration in operation', '', f"(failed: {sec['error']})", '']
    ok_time, ok_mem = bool(sec.get('met_time')), bool(sec.get('met_memory'))
    truth, fitted, std = sec['offset_T'], sec['fitted_offset_T'], sec['std_b']
    off = ', '.join(_f((f - t) / s, '.2f') for f, t, s in zip(fitted, truth, std))
    rows = [['log', f"{sec['duration_s'] / 3600:.2g} h: {sec['readings']:,} MagneticField, "
             f"{sec['attitudes']:,} Imu, {sec['currents']:,} BatteryState, "
             f"{sec['fixes']:,} NavSatFix", f"bag {_f(sec['bag_bytes'] / 1e6, '.0f')} MB (MCAP)"],
            ['read (open, decode, slerp, IGRF)', f"{_f(sec['read_median_s'], '.2f')} s",
             f"median of {sec['repeats']}"],
            ['fit_operation', f"{_f(sec['fit_median_s'], '.2f')} s",
             f"{sec['n_samples']:,} readings, success {sec['success']}"],
            ['read + fit', f"{_f(sec['total_median_s'], '.2f')} s",
             f"target {_f(sec['target_s'], 'g')} s: {_verdict(ok_time)}; CPU "
             f"{_f(sec.get('cpu_median_s'), '.2f')} s"],
            ['peak memory growth', f"{_f(sec['peak_growth_bytes'] / 1e6, '.0f')} MB",
             f"{_f(sec['memory_over_input'], '.2f')}x the bag; target "
             f"{_f(sec['target_memory'], 'g')}x: {_verdict(ok_mem)}"],
            ['offsets - truth', f'{off} sigma', 'x, y, z']]
    return ['## 6. Calibration in operation', '',
            f"Target: {TARGETS['operation']}: time {_verdict(ok_time)}, memory "
            f'{_verdict(ok_mem)}.', '',
            '`magcal fit BAG --attitude /imu/data --position /gps/fix --current '
            "/battery_state` on a synthetic one-hour bag, by the command's own path "
            '(`cli.fit_operation.operation_data`, then `fit_operation`) in a child process; '
            'memory: growth of its peak resident memory (VmHWM) from after the imports.',
            ''] + _table(['what', 'figure', 'detail'], rows)


def _fleet(sec: dict[str, Any]) -> list[str]:
    """Section fleet: logs per second of magcal fleet on 1 and 2 workers (fleet_bench.py)."""
    rows = []
    for c in sec['clusters']:
        rows.append([f"{c['workers']} worker{'s' if c['workers'] > 1 else ''}",
                     f"{_f(c['logs_per_s'], '.1f')} logs/s",
                     f"{_f(c['serial_logs_per_s'], '.1f')} logs/s",
                     f"{_f(1e3 * c['overhead_per_log_s'], '.1f')} ms",
                     f"{_f(1e3 * c['noop_task_s'], '.1f')} ms",
                     f"{_f(c['startup_s'], '.1f')} s"])
    return ['## A fleet (magcal fleet)', '',
            f"{sec['logs']} simulated bags of {sec['samples_per_log']} readings "
            '(`magcal fit BAG --field 50uT` each), one Dask task per log on a LocalCluster '
            f"of processes, {sec['cores']} cores; in turns with a plain loop over the same "
            "logs in one process. Overhead per log: the cluster's time per log minus the "
            f"loop's. 2 workers / 1 worker: {_f(sec['speedup_2_workers'], '.2f')}x.", ''
            ] + _table(['cluster', 'fleet', 'loop', 'overhead per log', 'empty task',
                        'start-up'], rows)[:-1] + [
                '', f"_Section measured {sec.get('measured', '?')} in "
                f"{_f(sec.get('seconds', math.nan), '.0f')} s._", '']


def _sessions(sec: dict[str, Any]) -> list[str]:
    """Render the scenarios' sessions: wall time against each target, one run each."""
    rows = []
    for name, target, what in (('drone', 90.0, '90 s of flight at 4x'),
                               ('orbit', 180.0, 'a day of orbit at 1 Hz (86 400 readings)')):
        run = sec.get(f'{name}_session', {})
        if not run:
            continue
        met = run.get('success') is True and (run.get('wall_s') or math.inf) <= target
        residual = ('' if run.get('residual_rms_T') is None else
                    f", residual {_f(run['residual_rms_T'] * 1e9, '.3g')} nT")
        rows.append([f'`./magcal session --scenario {name}` (target <= {target:.0f} s)',
                     f"{_f(run.get('wall_s'), '.1f')} s",
                     f"one run, {what}; CPU {_f(run.get('cpu_s'), '.0f')} s (the CLI and its "
                     f"nodes); exit {run.get('exit')}, success {run.get('success')}{residual}"
                     + ('; **met**' if met else '; missed')])
    return (["## 8. The scenarios' sessions", '',
             'Wall time of one `./magcal session --scenario NAME --json` start to summary, on '
             'a ROS domain of its own (test/bench/node_bench.py `run_sessions`).', '']
            + _table(['session', 'wall time', 'detail'], rows)
            + ['', f"_Section measured {sec.get('measured', '?')}._", ''])


def render(fig: dict[str, Any]) -> str:
    """Return BENCHMARKS.md for the figures."""
    sections = fig.get('sections', {})
    lines = ['# magcal benchmarks', '',
             'Written by `make bench` (`python test/bench/run_benchmarks.py`); the raw figures '
             'are in BENCHMARKS.json. Each timing is the median of several repeats after a '
             'warm-up; ratios compare figures measured side by side in the same run. A missed '
             'target is reported as missed.', '']
    renderers = {'accuracy': _accuracy, 'seed_method': _seed, 'scaling': _scaling,
                 'peers': _peers, 'node': _node}
    body: list[str] = []
    summary: list[str] = []
    for name, renderer in renderers.items():
        if name in sections:
            try:
                part = renderer(sections[name])
            except (KeyError, TypeError) as err:
                part = [f'## {name}', '', f'(could not render: {type(err).__name__}: {err})',
                        '']
            title = part[0].lstrip('# ')
            summary += [f'- {title}: ' + line[len('Target: '):] for line in part
                        if line.startswith('Target: ')]
            body += part[:-1] + ['', f"_Section measured {sections[name].get('measured', '?')}"
                                 f" in {_f(sections[name].get('seconds', math.nan), '.0f')} "
                                 's._', '']
    if 'node_small' in sections and 'node' in renderers:
        body[-1:] = _node_small(sections['node_small']) + ['']
    if 'operation' in sections:  # after the node and its small run
        part = _operation(sections['operation'])
        summary += [f'- {part[0].lstrip("# ")}: ' + line[len('Target: '):] for line in part
                    if line.startswith('Target: ')]
        body += part
    if 'fleet' in sections:
        body += _fleet(sections['fleet'])
    if 'sessions' in sections:
        body += _sessions(sections['sessions'])
    lines += ['## Targets at a glance', ''] + summary + ['']
    lines += _machine(fig) + body
    lines += NOTES
    return '\n'.join(lines)


#: What the figures do not say by themselves (kept with the renderer so they travel with it).
NOTES = [
    '## Notes', '',
    '- Library optimizations made for section 3 (commits 376adb9, 71dc3bd): the scalar '
    'residual in blocks of 4096 samples; beyond 32768 samples the Jacobian is never stored '
    '(a block operator accumulates J^T W J and J^T W r; the Huber rows of the final Fisher '
    'correction are evaluated on those samples alone); blocked quadric start, direction '
    'cells and calibrated rows; in-place weights; large arrays freed before the result is '
    'assembled. Measured side by side in one process against the code before them (robust '
    'scalar fit, 10^6 samples): time 0.64 s -> 0.41 s on a quiet moment (1.5-2.6x across '
    'loaded moments), tracemalloc peak 362 MB -> 108 MB; parameters equal to 3e-11 of their '
    'CRLB; every calibration test passes unchanged.',
    '- Section 1 misses: with the Monte Carlo sampling error shown (an rms over k draws is '
    'uncertain by about 1/sqrt(2k)) and the max taken over 9 to 24 parameters, a max ratio '
    'a little above 1.1 is within sampling for the 100-draw rows (the Ørsted clean row at '
    '1.18 and the thin-shell hard-iron row at 1.17, medians 1.01 and 1.00); the thin-shell '
    'bisection is not robust (outliers: about 17x the bound) and still does not converge on '
    'a half sphere. Since the bisection searches centred, scaled readings every half-sphere '
    'draw runs all 100 passes (some 115 000 cost evaluations) and ends "sigma still falling '
    'after 100 passes: B_z, A_z walked out of their initial intervals and were still '
    'moving": 100 of 100 draws in the run of 2026-12-16, 470 s for that row on the loaded '
    'machine (the whole section took 59 s on 2026-12-14, when those draws stopped early).',
    '- Hard-iron MEMS (section 1, added 2026-12-16): the sensor that the old wrong-reference '
    'check refused fits in all 400 / 400 / 100 draws of the vector, scalar and thin-shell '
    'estimators, with the noise estimated from each draw: rms/CRLB max 1.04, 1.07 and 1.17 '
    '(medians 1.02, 1.00, 1.00), reported sigma / CRLB 1.000, 0.999 and 1.001 (offsets, for '
    'the thin shell), residual / floor 1.00.',
    '- Section 4 (run of 2026-12-16, after the estimator fixes): every leave-one-out fold of '
    'every set now fits; the hj2 fold 5 that ended "maximum number of iterations reached" '
    'converges and is scored (its held-out shot misses by about 9000 ppm for every method, '
    'which raises every hj2 score alike). Strictly worse than the best peer on 8 of 16 sets '
    '(was 12), by more than 1 % on 2 (was 3): ai 1.013x and hj2 1.076x. On clean data the '
    'robust fit now costs nothing: a one-off run of the same scoring with '
    '`fit(..., robust=False)` gives the same held-out residual to 0.03 % on 13 of the 14 '
    'clean sets (with outliers: robust 963.6 against plain 1308.3 ppm, 22.7 against 99.9). '
    'The exception is hj2: with shot 10 held out the robust fit rejects one of the 23 '
    'training shots and shot 10 then misses by 11 300 ppm instead of 8200, so hj2 scores '
    '4898.9 ppm robust against 4630.3 plain (1.058x). The plain maximum-likelihood fit '
    'itself is 1.013x mag-cal on ai and 1.017x on hj2: what remains there is the cost '
    'function on 24 real shots whose residuals are thousands of ppm, not the robust fit.',
    '- The default-session row of section 5 (135.6 s of wall time, 248 s of CPU) was '
    'measured on 17dd20f, before commit f395e74: that run showed the sim driver taking one '
    'produced field per executor wake-up and falling behind the coil, so that the session '
    'waited some 100 s for it. With the driver taking its fields in batches, the same '
    'default session took 37.2 s of wall time and 30.8 s of CPU (one run right after, same '
    'idle machine; 141 s and 263 s for the code before it, in the run just before).',
    '- Section 5 (16 Dec 2026, evening): the node takes its readings in batches '
    '(`node_main.batch_subscription`: one executor wake-up takes up to 101 waiting messages, '
    'one lock and one vectorised correction per batch), which is why it outpaces the bare '
    "subscriber that takes one message per wake-up of rclpy's SingleThreadedExecutor (the "
    "wait set is rebuilt for every message). rclpy 7.1.5's experimental EventsExecutor is in "
    'the Jazzy wheels: the diagnostic row shows a bare subscriber on it; the node does not '
    'use it (its batches take messages from the reader themselves, which the events '
    'executor, counting ready events, does not expect). Earlier runs of this section were '
    'publisher-limited: a reliable KEEP_ALL writer that built each message in the loop ran '
    'at 561-707 msg/s, about the bare rate, so they measured the publisher and DDS flow '
    'control.',
    *report_speed.notes(),
    '',
]
