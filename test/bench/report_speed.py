"""The text of BENCHMARKS.md on the fit's speed (sections 2-4 and the notes of issue 30).

Kept apart from :mod:`.report` (which renders the tables) so that neither file grows past
600 lines; :mod:`.report` calls these functions where the sections say where the time goes.
"""

from __future__ import annotations

from typing import Any

#: The changes of issue 30 (24 Dec 2026), each timed beside the code before it: every
#: version imported side by side in one process and called in turns (median of 300 calls
#: for the small sets, 6-60 for the large ones). Columns: 200 samples (section 2), 1000
#: (MEMS clean), 1000 with 2 % outliers, 23 (cave ai fold), 11373 (QMC5883L training half),
#: 10^5 and 10^6 (section 3). Each value is the speed-up of that change alone.
STEPS = [
    ('62c403a', 'the residual and Jacobian at the start, which the solver evaluated again at '
     'the same point, the transposed raw rows and the median raw modulus computed once; medians '
     'by partition', (1.36, 1.30, 1.20, 1.33, 1.08, 1.04, 1.04)),
    ('234c3f5', 'the small factorizations through scipy.linalg.lapack (dgesv, dpotrf, '
     "dsyevd: numpy.linalg's drivers without its wrappers); the start's calibrated rows and "
     'direction cells reused for the coverage when the solver ends where it started',
     (1.14, 1.09, 1.09, 1.10, 1.00, 1.01, 1.00)),
    ('e7ff3e0', 'one absolute value per robust judgement; medians of temporaries in place',
     (1.08, 1.06, 1.04, 1.07, 1.10, 1.00, 0.99)),
    ('d51cbe3', 'no products with unit weights or unit noise factors in the solver; the '
     'observability gate at the start by a Cholesky factorization clear of the threshold',
     (1.06, 1.04, 1.02, 1.05, 1.00, 1.01, 0.94)),
    ('72903a7', 'finiteness from one sum; no sign flip of a positive diagonal; the products '
     'of the quadric in whole-block operations', (1.06, 1.04, 1.04, 1.06, 1.01, 1.00, 1.07)),
    ('75bf65b', 'a robust judgement that finds nothing beyond the cut decided by counting '
     'instead of partitioning for the MAD; the large-N sweep in blocks of 16384',
     (1.02, 1.02, 1.01, 1.01, 1.01, 1.20, 1.02)),
    ('7cc7a79', 'the rounding floor (a median over every raw modulus) only when a noise level '
     'falls below its bound', (0.97, 0.98, 0.99, 0.98, 1.00, 1.11, 1.24)),
    ('d418204', "the coverage's direction cells from the residual figures' moduli",
     (1.01, 1.01, 1.00, 1.01, 1.01, 1.02, 0.80)),
    ('5cd4bd7', 'unit balance weights without a factor table',
     (1.01, 1.01, 1.01, 1.01, 1.00, 1.01, 1.11)),
    ('952f215', 'the observability gate from J^T W J scaled afterwards (one N-sized temporary)',
     (1.01, 1.01, 1.00, 1.01, 1.14, 1.00, 1.04)),
    ('b65008b', "the saturation check's counts at once; dgesv for the Gauss-Newton step",
     (1.05, 1.04, 1.03, 1.02, 1.00, 1.00, 1.09)),
    ('6d16eb7', 'a fix (a fit beyond 32768 samples with raw_std raised since d418204); the '
     "quadric's 3x3 solve by dgesv", (1.01, 1.01, 1.01, 1.02, 1.01, 1.00, 1.10)),
    ('018c191', "unit weights allocated once; the cells' clip without its wrapper",
     (1.01, 1.01, 1.01, 1.01, 1.01, 0.99, 0.98)),
    ('f99788e', 'the weighted Jacobian in one scratch array per solve',
     (1.00, 1.00, 1.00, 1.00, 0.96, 1.00, 1.02)),
]
#: Totals of the same run (base 3270949 -> f99788e), and of runs with the two versions only.
STEPS_TOTAL = (2.06, 1.78, 1.51, 1.83, 1.35, 1.45, 1.41)
PAIR_TOTAL = '1.71x (200 samples), 1.55x (1000), 1.39x (1000, 2 % outliers), 1.58x (24 ' \
    'shots), 1.11-1.22x (11373), 1.38x (10^5), 1.39x (10^6)'


#: The second round of issue 30 (24 Dec 2026, branch h-perf), each change timed beside the
#: code before it: the three versions (182c605, e1d181b, b13c3db) imported side by side in one
#: process and called in turns, twice (the two runs agreed to 0.02). Columns: 24 shots (cave
#: ai), 100 and 100 with 2 % outliers (the fluxgate training halves of section 4), 500 and 500
#: with 2 % outliers (the MEMS training halves), 11373 (QMC5883L training half), 10^5, 10^6.
ROUND2 = [
    ('e1d181b', "every block temporary in scratch reused across blocks (the sweep's, the "
     "residual's, the quadric's, the calibrated rows', the direction cells'); residual figures "
     'summed in blocks beyond 32768 samples; the lean solver cost (sum z^2 / sigma^2 from the '
     "fused sweep's residuals: no weight array, no three-operand einsum); unit weights flagged "
     'by the solver', (0.99, 1.00, 0.99, 1.00, 1.00, 1.01, 1.00, 1.06)),
    ('b13c3db', 'a trial point evaluated with its Jacobian, into a second buffer, so that '
     'its acceptance costs no second evaluation (up to 32768 samples)',
     (1.05, 1.00, 1.06, 1.05, 1.09, 1.07, 0.98, 1.01)),
]
ROUND2_TOTAL = (1.04, 1.00, 1.05, 1.05, 1.10, 1.08, 1.02, 1.07)

#: The third round of issue 30 (24 Dec 2026), timed by test/bench/versions.py: the code before
#: it (1c92b7a) and after it each in child processes of their own, in turns, five rounds,
#: median. Columns: 24, 200 and 1000 synthetic samples, 1000 with 2 % outliers, a 23-shot cave
#: fold, 3000 (a fleet log's size), the QMC5883L training half (11373), 10^4, 10^5, 10^6.
ROUND3_COLUMNS = ('24', '200', '1000', '1000 2 %', '23', '3000', '11373', '10^4', '10^5',
                  '10^6')
ROUND3 = [
    ('3781352, 08d04dc', "the fit's large temporaries (the scalar Jacobian and the trial's, "
     "their weighted copy, the quadric's design, centred rows and weighted copy, the blocks' "
     'work of the residual and the sweep) kept per thread from one fit to the next '
     '(calibration/scratch.py; arrays under 128 KiB are made afresh)',
     (0.99, 0.99, 0.99, 0.98, 0.98, 1.50, 1.47, 1.62, 1.18, 0.96)),
]

#: The compiled probe (test/bench/compiled_probe.py, numba 0.68.1 installed apart), one run on
#: section 4's training sets: (set, N, probe with CalibrationData / peer, ours / peer).
PROBE = [('cave 24-shot folds', 23, '0.32-0.33', '4.2-4.3'),
         ('synthetic fluxgate clean', 100, '0.62', '3.1'),
         ('synthetic fluxgate 2 % outliers', 100, '1.04', '6.9'),
         ('synthetic MEMS clean and half sphere', 500, '1.76-1.97', '3.0-3.3'),
         ('synthetic MEMS 2 % outliers', 500, '3.19', '7.1'),
         ('QMC5883L training halves', 11373, '4.68-4.73', '3.1-3.7')]

#: The work counted (test/bench/work_count.py), one run on section 4's training sets, 24 Dec
#: 2026 (d764f9b): (set, N, our quadric starts, our model evaluations, our Python-level calls,
#: the peer's, section 4's time ratio ours / fastest peer of the 15:03 run).
WORK = [('cave 24-shot folds', 23, 1, 2, 602, 208, '3.9-4.4'),
        ('synthetic fluxgate clean', 100, 1, 1, 529, 208, '3.3'),
        ('synthetic fluxgate 2 % outliers', 100, 2, 4, 932, 208, '6.8'),
        ('synthetic MEMS clean and half sphere', 500, 1, 2, 587, 208, '3.3-3.4'),
        ('synthetic MEMS 2 % outliers', 500, 2, 6, 1053, 208, '6.3'),
        ('QMC5883L filtered half', 11373, 2, 3, 859, 208, '1.4'),
        ('QMC5883L noisy half', 11372, 2, 4, 926, 208, '1.6')]


def seed_time(gn: dict[str, Any], ts: dict[str, Any]) -> str:
    """Return section 2's paragraph on where Gauss-Newton's time goes."""
    evaluations = gn['evaluations']
    return (f'Where the time goes: Gauss-Newton needs {evaluations} residual evaluation'
            f"{'s' if evaluations != 1 else ''} (the start's, which the observability gate "
            f"and the solver share) against the bisection's {ts['evaluations']}; at 200 "
            'samples its wall time is the fixed per-call work behind the figures the result '
            'reports: the quadric start, the robust start and the direction balance, the '
            'observability gate and the final eigen-analysis, the covariance and the CRLB, '
            'the coverage, the residual figures and the data hash. Issue 30 (24 Dec 2026) '
            'cut it without dropping a figure: each computed once, LAPACK without '
            "numpy.linalg's wrappers, no products with unit factors, robust judgements by "
            'counting (see the notes, change by change); a robust 200-sample fit makes some '
            '510 Python-level calls (was some 1040) and takes 1.7-2.1x less time than the code '
            'before it, measured in turns in one process, every figure unchanged '
            '(test/bench/equality.py); a second round (notes) took another 1.00-1.10x at 24 '
            'to 11373 samples (a trial point evaluated once, with its Jacobian). The ratio in '
            'the table is of medians taken in turns '
            'in this run on a shared machine (see Machine); it moves by several percent with '
            'the load.')


def scaling_why() -> str:
    """Return section 3's paragraph on why the 10^6 fit is above 20 einsum passes."""
    return ('Why the time target is missed (the stages of the 10^6 fit timed in one process, '
            '24 Dec 2026, second round of issue 30; in einsum passes of that process, whose '
            'load made the whole fit 27-31 of them): the two Gauss-Newton sweeps about 11 (each '
            'gives the residual, the gain and J^T W J, J^T W r of a block of 16384 samples: '
            'some 50 element-wise operations, 10.8 ns a sample in the CPU cache, and the 9x9 '
            'Gram product, 8.6 ns a sample at some 19 GFlop/s); the quadric start 4.4 (its '
            "9-row design and Gram product); the start's relative errors and robust judgement "
            '1.8; the direction cells of the balance 2.2; the calibrated rows, residual figures '
            "and coverage cells of the result 3; the input checks 1.3; the solver's and the "
            "estimator's own per-sample work about 2; the sha256 of the data in a thread beside "
            'the fit. 20 passes would leave some 9 for everything but the two sweeps and the '
            "quadric's Gram product, whose arithmetic alone is some 11. Measured and not "
            'kept, each beside the code it would replace: the sweep split between two threads '
            '(numpy and BLAS release the GIL) takes 31.5 ms against 26.5 ms in one (40 ms of '
            'CPU: the blocks contend for memory and the GIL between operations); the 3x3 '
            'products of a block through BLAS (matmul) 213 us against 207 us per 16384 samples; '
            "the Gram product by dsyrk 130 us against the 9x9 GEMM's 86 us per 8192; scratch "
            'buffers instead of fresh temporaries gain 1.06x at 10^6 (kept, e1d181b), and kept '
            'from one fit to the next 0.96-1.03x (kept, third round: it pays at 3000 to 10^5 '
            'samples, notes). A compiled '
            'kernel was measured and does not pay: '
            'numba 0.68.1 (installed in a scratch directory, not a dependency) runs the fused '
            "sweep as one loop in 61-79 ms against numpy's 21-23 ms at 10^6, and 62 ms when it "
            'only fills each block for the same BLAS products (its scalar square roots and '
            'divisions and the 45 accumulations do not vectorize); with fastmath it takes '
            '65 ms and its residuals differ by 2.7e-12, which would break the equality of '
            'the results. So the numpy path stays the only one and no dependency is added.')


def peers_time(by_set: dict[str, dict[str, dict[str, Any]]], methods: list[str]) -> list[str]:
    """Return section 4's lines on the time target of issue 30 (ours <= the fastest peer)."""
    ratios = []
    for name, group in by_set.items():
        ours = group[methods[0]].get('time_median_s')
        peers = [group[m].get('time_median_s') for m in methods[1:]]
        peers = [t for t in peers if t is not None]
        if ours is None or not peers:
            continue
        ratios.append((name, ours / min(peers)))
    if not ratios:
        return []
    met = all(r <= 1.0 for _, r in ratios)
    low = min(ratios, key=lambda item: item[1])
    high = max(ratios, key=lambda item: item[1])
    verdict = '**met**' if met else '**missed**'
    return [f"Time (issue 30: every fit at most the fastest peer's time on the same data) -> "
            f'{verdict}: ours / fastest peer {low[1]:.1f}x ({low[0]}) to {high[1]:.1f}x '
            f"({high[0]}). circuitpython-mag-cal's fit_ellipsoid is one linear least-squares "
            'solve and an eigen-decomposition (some 70 us for 24 shots); ours is a robust '
            'Gauss-Newton fit whose result also carries the covariance, the CRLB, the '
            'observability analysis, the coverage, the residual figures and the data hash, '
            'a fixed cost of some 0.3 ms that issue 30 cut by 1.4-1.8x and its second round by '
            'another 1.00-1.10x (notes) but not by the 3-5x that tying would need. Its third '
            'round (scratch kept between fits, notes) took 1.5-1.9x off the fits of 3000 to '
            '10^4 samples, where fresh memory pages had cost as much as the arithmetic, and '
            'nothing off the fits of up to 1000, which are all fixed cost. A compiled kernel '
            'of the same work pays only below some 100 samples (the compiled probe, notes): '
            "0.33x the peer's time for 23 shots, 1.8-3.2x it at 500 samples and 4.7x it at "
            "11373, where numpy's BLAS products outrun its scalar loops. No figure is "
            "computed lazily: the node's ~/calibration message (ros/conversions.py) reads every "
            'figure of every refit, so laziness would move that cost, not save it, and the data '
            "hash must be taken while the caller's arrays are as they were fitted. Our times "
            'include building the CalibrationData.', '']


def _gains(columns, changes, total: tuple[str, tuple] | None = None) -> list[str]:
    """Return a markdown table of changes (commit, what, speed-ups) and a total row."""
    rows = [('change', 'what', *columns), ('---',) * (2 + len(columns))]
    rows += [(commit, what, *(f'{g:.2f}' for g in gains)) for commit, what, gains in changes]
    if total is not None:
        rows.append(('all', total[0], *(f'{g:.2f}' for g in total[1])))
    return ['| ' + ' | '.join(row) + ' |' if row[0] != '---' else '|' + '---|' * len(row)
            for row in rows]


def round2() -> list[str]:
    """Return the notes on the second round of issue 30: each change beside the code before."""
    table = _gains(('24', '100', '100 2 %', '500', '500 2 %', '11373', '10^5', '10^6'),
                   ROUND2, ('182c605 -> b13c3db', ROUND2_TOTAL))
    return [
        '- Issue 30, second round (24 Dec 2026, branch h-perf): the three versions imported '
        'side by side in one process and called in turns (400 calls each for the small sets, '
        '30 and 12 for 10^5 and 10^6), two runs that agreed to 0.02; the training sets of '
        "section 4 and the N of section 3. Results: the shipped bags' calibration files are "
        'byte-identical apart from their timestamps, test/bench/equality.py finds its 318 '
        'cases within 2.1e-16 of 182c605 (bit for bit but the 10^6 residual_rms, whose blocks '
        "now sum apart), the fit-equality fixture holds. Measured and not kept: the start's "
        'evaluation kept in a third Jacobian buffer for the robust restart at the start (one '
        'evaluation fewer with outliers) gave 1.02-1.03x on the outlier sets but 0.84x on '
        'the QMC5883L half (a third 0.8 MB buffer), in turns beside b13c3db. No figure is '
        'computed lazily (section 4 says why). Sections 2-4 above are measured on this '
        "round's code (b13c3db).",
        '',
        *table, '',
    ]


def round3() -> list[str]:
    """Return the notes on the third round of issue 30 and on the compiled probe."""
    table = _gains(ROUND3_COLUMNS, ROUND3)
    probe = ['| data set | N | probe / peer | ours / peer |', '|---|---|---|---|']
    probe += [f'| {name} | {n} | {a} | {b} |' for name, n, a, b in PROBE]
    return [
        '- Issue 30, third round (24 Dec 2026): fresh memory pages. A fit of some thousands of '
        "samples made its (9, N) Jacobians, their weighted copy and the quadric's design "
        "afresh on every call; above glibc's 128 KiB threshold each is memory the kernel faults "
        'in page by page, and the same fit of the QMC5883L half ran in 2.6 ms instead of '
        '4.6 ms with MALLOC_TOP_PAD_ set (one process each). Kept per thread from '
        'one fit to the next (calibration/scratch.py, at most 4 MB per name), they cost no '
        'faults; every result is bit for bit what it was (test/bench/equality.py, 318 cases, '
        "largest relative difference 0). Section 3's peak now counts the scratch a fit reuses "
        '(the kept MB column). Measured in processes, not in turns in one process: two versions '
        'in one process share its heap, whose memory the kept scratch holds, and in turns the '
        'code before this change ran as fast as the code after it (2564 and 2568 us at 11373 '
        'samples). Repeated runs moved the 11373 column between 1.47 and 1.87 and the 10^6 '
        'column between 0.96 and 1.03. The free-mode refits of section 5 (49-1435 kept '
        'samples) are below the size where this matters and cost what they did (the 24-1000 '
        "columns), as does the corrector, whose code is not the fit's.",
        '',
        *table, '',
        '- The compiled probe (issue 30, 24 Dec 2026): does a compiled kernel pay where the fit '
        'is all fixed cost? test/bench/compiled_probe.py does in numba loops (numba 0.68.1, '
        'installed apart, no fastmath) the work of our default fit: the quadric start, the '
        "start's MAD, the balance cells, Gauss-Newton with its trial points, Huber IRLS and "
        'the refit of the inliers where there are outliers, the covariance, the eigen-analysis, '
        'the coverage and the residual figures; on the clean sets its parameters agree with ours '
        'within 7e-16 of the largest, with outliers within 2e-11 (it does not reproduce the '
        "balance's weighted restart, so on the half sphere and the QMC5883L halves they differ "
        'by 1e-4). Timed in '
        "turns in one process with ours and the peer, on section 4's training sets (the probe's "
        "time includes building the CalibrationData): it beats the peer's time only on the "
        'smallest sets, so a compiled path alone would not meet the target at 500 samples and '
        'beyond, and the numpy path stays the only one.',
        '',
        *probe, '',
        *work(),
    ]


def work() -> list[str]:
    """Return the note on the work a fit does beside the fastest peer's (issue 30)."""
    rows = ['| data set | N | quadric starts | model evaluations | our calls | peer calls '
            '| calls ours / peer | time ours / peer |', '|---|---|---|---|---|---|---|---|']
    rows += [f'| {name} | {n} | {q} | {e} | {ours} | {peer} | {ours / peer:.2f} | {t} |'
             for name, n, q, e, ours, peer, t in WORK]
    return [
        '- The work counted (issue 30, 24 Dec 2026): why the time target of section 4 is missed. '
        'test/bench/work_count.py counts, on the training sets, the passes over the data that '
        'our estimate needs (the quadric start, which is the whole estimate of the peer, and '
        'the evaluations of the residual and Jacobian of the model) and the Python-level calls '
        'of one fit, ours and those of circuitpython-mag-cal (functions and C functions, '
        'sys.setprofile). The peer makes one least-squares solve, an eigen-decomposition and '
        'its uniformity figure in 208 calls. Our fit makes the same quadric start, then one or '
        'two Gauss-Newton evaluations to reach the maximum-likelihood estimate that section 1 '
        'scores against the CRLB, with outliers the Huber iterations and the refit of the '
        'inliers (4-6 evaluations and a second start), and the figures the peer does not '
        'report. Where the data are small every call costs about the same whoever makes it, '
        'and the time ratio follows the call ratio; at 11373 samples the passes over the data '
        'decide it. Section 4 is therefore missed by design as much as by code: tying the peer '
        'means fewer calls than it makes (a third of ours) for two to eight times its passes '
        'over the data.',
        '',
        *rows, '',
    ]


def notes() -> list[str]:
    """Return the notes on issue 30: each change's gain, the equality check, the node."""
    table = _gains(('200', '1000', '1000 2 %', '23', '11373', '10^5', '10^6'), STEPS,
                   ('base 3270949 -> f99788e', STEPS_TOTAL))
    return [
        '- Issue 30 (24 Dec 2026), the speed of the fit with every figure kept. Each change timed '
        'beside the code before it: all fifteen versions imported side by side in one process '
        '(their calibration packages from git worktrees) and called in turns, so that each '
        "saw the same machine load; a step below 1 is within that run's noise (the 10^6 "
        'column, 6 calls each, moves by some 10 %). Samples: 200 (section 2), 1000 MEMS '
        'clean and with 2 % outliers, a 23-shot cave fold, the QMC5883L training half, and '
        f'the 10^5 and 10^6 of section 3. With only the two versions in turns: {PAIR_TOTAL}. '
        'Two later commits are not in the table (08e2118 keeps models.py near 600 lines, '
        "3995373 saves a pass over the balance's weights).",
        '',
        *table, '',
        *round2(),
        *round3(),
        '- Equality of the results (issue 30): test/bench/equality.py fits the shipped bags '
        '(in process and through `magcal fit BAG --json`), the QMC5883L and 24-shot real '
        'data (whole, training halves, every leave-one-out fold), the synthetic sets of '
        'sections 1-4 (10^6 included), per-sample noise, references with their own noise, priors, '
        'Ørsted scalar and vector fits, a refused (undetermined) fit and heavy outliers: 318 '
        'cases, every number of every field of the result and of its JSON (covariance, std '
        'and CRLB included) within 1.9e-15 relative of the code before (3270949), every text, '
        'count and flag equal; up to 75bf65b the results were equal bit for bit, since then '
        'the 10^5 and 10^6 sweeps sum their blocks in another grouping. '
        'src/magcal_node/test/calibration/test_fit_equality.py checks 15 of them in make test '
        'against a fixture saved from the code before.',
        '- The node (issue 30, in turns in one process, base 3270949 against f99788e): the '
        'free-mode refit of the kept samples (the sample set of section 5, scalar against '
        '50 uT) 0.62 -> 0.42 ms with 49 kept (1.48x), 0.68 -> 0.46 ms with 181 (1.49x), '
        '0.81 -> 0.55 ms with 638 (1.49x), 0.92 -> 0.66 ms with 1435 (1.40x); the '
        "corrector's per-reading cost is the same (its code is not the fit's: 9.2 and "
        '9.3 us for one reading, 0.30 and 0.30 us per reading in batches of 101).',
    ]
