"""Probe: what the robust scalar fit's work costs compiled, beside ours and the peer (issue 30).

Not product code, and not run by ``make bench``: numba is not a dependency. Run it with numba
installed apart (``pip install --target /tmp/nb numba==0.68.1``, then delete the numpy that
pip put beside it, so that the project's own numpy is the one imported)::

    python -m bench.compiled_probe /tmp/nb          (from test/, the environment of env.sh)

The probe does in compiled loops the work our default fit does (section 4's ``fit(data,
field=50uT)``): the quadric start on centred, scaled samples, the start's relative errors and
their MAD, the direction cells and the balance cap, Gauss-Newton with a trial point evaluated
with its normal equations, and with outliers Huber IRLS followed by the plain refit of the
inliers, then the covariance, the eigen-analysis of the normalized information, the coverage
and the residual figures. It does not reproduce every decision of the product (the rounding
floor, the balance's weighted restart, the re-judging), so its estimate is compared with ours
(the largest parameter difference relative to the largest parameter) rather than assumed.
Every time is the median of interleaved loops in one process: the probe's kernel, the probe
with ``CalibrationData`` built as ours is, ours, and circuitpython-mag-cal, on section 4's own
training sets.
"""

from __future__ import annotations

import sys
import time

import numpy as np

HUBER_K, REJECT_K, BALANCE_CAP = 2.5, 5.0, 4.0


def build(njit):
    """Return the probe's compiled fit ``fit_kernel(raw, F) -> (m, cov, eig, its, ...)``."""

    @njit(cache=True)
    def cells_of(cal):
        n = cal.shape[1]
        out = np.empty(n, np.int64)
        for i in range(n):
            c0, c1, c2 = cal[0, i], cal[1, i], cal[2, i]
            mod = np.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
            z = min(max(c2 / mod if mod > 0.0 else c2, -1.0), 1.0)
            band = min(int((z + 1.0) * 3.0), 5)
            sector = min(int((np.arctan2(c1, c0) + np.pi) * 4.0 / np.pi), 7)
            out[i] = band * 8 + sector
        return out

    @njit(cache=True)
    def evaluate(m, raw, f, w, h, grad, z, want):
        n = raw.shape[0]
        cost = 0.0
        jac = np.empty(9)
        h[:, :] = 0.0
        grad[:] = 0.0
        for i in range(n):
            d0, d1, d2 = raw[i, 0] - m[6], raw[i, 1] - m[7], raw[i, 2] - m[8]
            y0 = d0 * m[0] + d1 * m[1] + d2 * m[2]
            y1 = d1 * m[3] + d2 * m[4]
            y2 = d2 * m[5]
            mod = np.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
            u0, u1, u2 = y0 / mod, y1 / mod, y2 / mod
            r0, r1, r2 = u0 * m[0], u0 * m[1] + u1 * m[3], u0 * m[2] + u1 * m[4] + u2 * m[5]
            g = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
            r = mod - f
            z[i] = r / g
            wi = w[i] / (g * g)
            cost += wi * r * r
            if want and w[i] > 0.0:
                jac[0], jac[1], jac[2] = u0 * d0, u0 * d1, u0 * d2
                jac[3], jac[4], jac[5] = u1 * d1, u1 * d2, u2 * d2
                jac[6], jac[7], jac[8] = -r0, -r1, -r2
                for k in range(9):
                    wk = wi * jac[k]
                    grad[k] += wk * r
                    for j in range(k + 1):
                        h[k, j] += wk * jac[j]
        if want:
            for k in range(9):
                for j in range(k):
                    h[j, k] = h[k, j]
        return cost

    @njit(cache=True)
    def solve_gn(m, raw, f, w, z, max_it):
        n = raw.shape[0]
        h, grad = np.zeros((9, 9)), np.zeros(9)
        ht, gt = np.zeros((9, 9)), np.zeros(9)
        zt = np.empty(n)
        cost = evaluate(m, raw, f, w, h, grad, z, True)
        dof = max(np.sum(w > 0.0) - 9.0, 1.0)
        its = 0
        for its in range(1, max_it + 1):
            dg = np.sqrt(np.diag(h))
            scaled = h / np.outer(dg, dg)
            step = -np.linalg.solve(scaled, grad / dg) / dg
            if np.sqrt(max(step @ h @ step / (cost / dof), 0.0) / 9.0) < 1e-3:
                break
            trial = m + step
            cost_t = evaluate(trial, raw, f, w, ht, gt, zt, True)
            if not cost_t <= cost * (1.0 + 1e-12):
                break
            m, cost = trial, cost_t
            h[:, :], grad[:], z[:] = ht, gt, zt
        return m, h, cost, its

    @njit(cache=True)
    def fit_kernel(raw, f):
        n = raw.shape[0]
        centre = np.zeros(3)
        for i in range(n):
            centre += raw[i]
        centre /= n
        ss = 0.0
        for i in range(n):
            for j in range(3):
                ss += (raw[i, j] - centre[j]) ** 2
        scale = np.sqrt(ss / n)
        gram, rhs, row = np.zeros((9, 9)), np.zeros(9), np.empty(9)
        for i in range(n):
            x = (raw[i, 0] - centre[0]) / scale
            y = (raw[i, 1] - centre[1]) / scale
            zz = (raw[i, 2] - centre[2]) / scale
            row[0], row[1], row[2] = x * x, y * y, zz * zz
            row[3], row[4], row[5] = 2 * x * y, 2 * x * zz, 2 * y * zz
            row[6], row[7], row[8] = 2 * x, 2 * y, 2 * zz
            for k in range(9):
                rhs[k] += row[k]
                for j in range(k + 1):
                    gram[k, j] += row[k] * row[j]
        for k in range(9):
            for j in range(k):
                gram[j, k] = gram[k, j]
        coef = np.linalg.solve(gram, rhs)
        q = np.array([[coef[0], coef[3], coef[4]], [coef[3], coef[1], coef[5]],
                      [coef[4], coef[5], coef[2]]])
        cn = -np.linalg.solve(q, coef[6:9].copy())
        upper = np.linalg.cholesky(q / (1.0 + cn @ q @ cn)).T * (f / scale)
        b = centre + scale * cn
        m = np.array([upper[0, 0], upper[0, 1], upper[0, 2], upper[1, 1], upper[1, 2],
                      upper[2, 2], b[0], b[1], b[2]])
        cal, e = np.empty((3, n)), np.empty(n)
        for i in range(n):
            d = raw[i] - b
            cal[:, i] = upper @ d
            e[i] = abs(np.sqrt(cal[0, i] ** 2 + cal[1, i] ** 2 + cal[2, i] ** 2) / f - 1.0)
        start_mad = np.median(e)
        counts = np.bincount(cells_of(cal), minlength=48)
        capped = np.any(counts > BALANCE_CAP * np.median(counts[counts > 0].astype(np.float64)))
        w, z = np.ones(n), np.empty(n)
        m, h, cost, its = solve_gn(m, raw, f, w, z, 50)
        s = 1.482602218505602 * np.median(np.abs(z))
        robust = np.max(np.abs(z)) > REJECT_K * s
        if robust:                          # Huber IRLS, then the plain refit of the inliers
            for _ in range(25):
                s = 1.482602218505602 * np.median(np.abs(z))
                for i in range(n):
                    a = abs(z[i])
                    w[i] = 1.0 if a <= HUBER_K * s else (
                        HUBER_K * s / a if a <= REJECT_K * s else 0.0)
                m_new, h, cost, k = solve_gn(m, raw, f, w, z, 1)
                its += k
                moved = np.max(np.abs(m_new - m)) <= 1e-12 * np.max(np.abs(m))
                m = m_new
                if moved:
                    break
            for i in range(n):
                w[i] = 1.0 if abs(z[i]) <= REJECT_K * s else 0.0
            m, h, cost, k = solve_gn(m, raw, f, w, z, 50)
            its += k
        sigma2 = cost / max(np.sum(w > 0.0) - 9.0, 1.0)
        cov = np.linalg.inv(h) * sigma2
        dg = np.sqrt(np.diag(h))
        eig = np.linalg.eigvalsh(h / np.outer(dg, dg))
        upper = np.array([[m[0], m[1], m[2]], [0.0, m[3], m[4]], [0.0, 0.0, m[5]]])
        sum_r = sum_e = 0.0
        for i in range(n):
            cal[:, i] = upper @ (raw[i] - m[6:9])
            mod2 = cal[0, i] ** 2 + cal[1, i] ** 2 + cal[2, i] ** 2
            sum_r += (np.sqrt(mod2) - f) ** 2
            sum_e += (mod2 - f * f) ** 2
        coverage = np.count_nonzero(np.bincount(cells_of(cal), minlength=48)) / 48.0
        return m, cov, eig, its, coverage, sum_r, sum_e, start_mad, capped, robust

    return fit_kernel


def _median_times(funcs, seconds: float = 0.4, rounds: int = 7) -> list[float]:
    """Return the median per-call time [s] of each function, timed in interleaved loops."""
    reps = []
    for func in funcs:
        start = time.perf_counter()
        func()
        reps.append(max(1, int(seconds / rounds / max(time.perf_counter() - start, 1e-6))))
    times: list[list[float]] = [[] for _ in funcs]
    for _ in range(rounds):
        for k, func in enumerate(funcs):
            start = time.perf_counter()
            for _ in range(reps[k]):
                func()
            times[k].append((time.perf_counter() - start) / reps[k])
    return [float(np.median(t)) for t in times]


def main() -> None:
    """Print the probe's table over section 4's training sets."""
    sys.path.append(sys.argv[1] if len(sys.argv) > 1 else '/tmp/nb')
    import numba

    from magcal_node.calibration import CalibrationData, fit

    from . import peers

    kernel = build(numba.njit)
    peers.ensure_peers()
    print(f'numba {numba.__version__}')
    print(f"{'data set':44s} {'N':>6s} {'probe us':>9s} {'+ data us':>9s} {'ours us':>9s} "
          f"{'peer us':>9s} {'probe+data / peer':>17s} {'param diff':>10s} {'robust':>6s}")
    for name, spec in peers.datasets().items():
        raw, units = spec['raw'], spec['units']
        train = raw if spec['train'] is None else raw[spec['train']]
        if spec['train'] is None:
            train = train[1:]               # a leave-one-out fold, as section 4 times them
        f = spec['field']
        ours = fit(CalibrationData(train, units=units), field=f)
        probe = kernel(np.ascontiguousarray(train), f)
        # (both in the scalar fit's nine terms: M upper triangular, then the offset)
        diff = float(np.max(np.abs(probe[0] - ours.parameters))
                     / np.max(np.abs(ours.parameters)))
        peer_in, _ = peers._peer_input(train, units)
        (t_probe, t_data, t_ours, t_peer) = _median_times([
            lambda: kernel(train, f),
            lambda: (CalibrationData(train, units=units), kernel(train, f)),
            lambda: fit(CalibrationData(train, units=units), field=f),
            lambda: peers._mag_cal(peer_in, f, units)])
        print(f'{name:44s} {len(train):6d} {t_probe * 1e6:9.1f} {t_data * 1e6:9.1f} '
              f'{t_ours * 1e6:9.1f} {t_peer * 1e6:9.1f} {t_data / t_peer:17.2f} {diff:10.1e} '
              f'{str(bool(probe[9])):>6s}', flush=True)


if __name__ == '__main__':
    main()
