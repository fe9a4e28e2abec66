"""Compiled inner loops of the planner's per-decision work (numba ``@njit(cache=True)``).

Why compiled: the waypoint-crossing rewards and the backups' action mix are a few loops over
(outcome, waypoint, row, radius) and (action, cell, move) whose numpy forms materialise every
intermediate as a full array (a crossing list of ~10⁵ entries, gathered ``(A, S)`` copies per move)
and run a dozen passes over each; as one loop each they touch every element once. The layout's path
metrics, its cell-to-target distances, the belief's resample and the crossing rewards' action mix are
compiled for the same reason (small arrays, where numpy's per-call cost outweighs the work). Each
kernel does the same arithmetic per element, in the same order, as the numpy expression it replaces,
so the results are bit-identical (``tests/test_kernels.py`` keeps the numpy forms as references) —
except :func:`root_values` (its sums in another order than numpy's pairwise sum and BLAS) and
:func:`cell_distances` (the ENU centre without BLAS's fused multiply-adds), equal to rounding.

Imported only by the functions that use it, so that a process that never plans (the SITL, a
replay, ``--help``) does not pay numba's import. The first call in a fresh checkout compiles the
kernels and writes them to numba's on-disk cache (``__pycache__`` next to this file, or numba's
user cache directory when that is read-only); later processes load them from there.
Pure: no I/O of its own, no clock, no random state.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "backup_cells", "backup_max", "band_distance", "bilinear_splat", "cell_distances", "crossing_runs", "csr_mix", "dilate_rows", "observation_scores",
    "observed_value", "push_mass", "root_values", "row_hull", "segment_distance", "warm_up",
]

_BIG = 1e12


@njit(cache=True)
def _capsule(x: float, r: float, du: float, dv: float, cu: float, cv: float, L: float, ok_u: bool, ok_v: bool):
    """``(lo, hi)``: the ``y`` with ``(x, y)`` within ``r`` of the segment ``(0,0)→(du, dv)`` (lo > hi:
    none); per element the arithmetic of :func:`tvpomdp_hil.model._capsule_interval`."""
    r2 = r * r
    h2 = r2 - x * x
    if h2 >= 0:
        h = math.sqrt(max(h2, 0.0))
        lo, hi = -h, h
    else:
        lo, hi = np.inf, -np.inf
    xd = x - du
    h2 = r2 - xd * xd
    if h2 >= 0:
        h = math.sqrt(max(h2, 0.0))
        lo = min(lo, dv - h)
        hi = max(hi, dv + h)
    xcv = x * cv
    if ok_u:
        a1 = (xcv - r) / cu
        a2 = (xcv + r) / cu
        lat_ok = True
    else:
        a1, a2 = -_BIG, _BIG
        lat_ok = abs(x) <= r
    xcu = x * cu
    if ok_v:
        t1 = (0.0 - xcu) / cv
        t2 = (L - xcu) / cv
        t_ok = L > 0
    else:
        t1, t2 = -_BIG, _BIG
        t_ok = (xcu >= 0) and (xcu <= L) and (L > 0)
    band_lo = max(min(a1, a2), min(t1, t2))
    band_hi = min(max(a1, a2), max(t1, t2))
    if lat_ok and t_ok and band_lo <= band_hi:
        lo = min(lo, band_lo)
        hi = max(hi, band_hi)
    return lo, hi


@njit(cache=True)
def _count_below(a: np.ndarray, v: int, inclusive: bool) -> int:
    """``searchsorted(a, v, side="right" if inclusive else "left")`` on a sorted int array."""
    lo, hi = 0, a.size
    while lo < hi:
        mid = (lo + hi) // 2
        if a[mid] < v or (inclusive and a[mid] == v):
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True)
def crossing_runs(
    uc: np.ndarray, du: np.ndarray, dv: np.ndarray, fl: np.ndarray, frac: np.ndarray,
    cu: np.ndarray, cv: np.ndarray, L: np.ndarray, ok_u: np.ndarray, ok_v: np.ndarray,
    wps: np.ndarray, wp_values: np.ndarray, weight: np.ndarray, action: np.ndarray,
    radii: np.ndarray, seg_off: np.ndarray, v0: float, c: float, nc: int, n_actions: int,
    columns: np.ndarray, pick_row: np.ndarray, pick_col: np.ndarray,
    starts: np.ndarray, ends: np.ndarray, touched: np.ndarray, out: np.ndarray, spans_buf: np.ndarray,
) -> np.ndarray:
    """The result of :func:`tvpomdp_hil.model.waypoint_crossing_rewards`, flat:
    ``(n_actions · n_rows · n_out,)``, the running sum of the runs' starts and ends; or, with
    ``pick_row``/``pick_col`` (positions in the rows and in the output columns; empty: all), only
    those cells: ``(n_actions · n_pick,)``, action-major.

    The rows whose move ``k`` can cross station ``u_w`` (``uc`` sorted): forward from
    ``u_w − (fl+1)·c ≤ u_row < u_w``, backward (``fl < 0``) from ``u_w ≤ u_row < u_w − fl·c``, found by
    bisection as ``searchsorted`` does. Crossings are visited radius by radius, forward then
    backward, by outcome, waypoint and row, the order of the numpy form's flat batch, and added to
    two accumulators (run starts, run ends) as its two ``bincount`` calls do. ``seg_off`` ``(K, 2)``
    moves each segment for the radius test (zeros: none); ``columns`` (sorted, distinct; empty: every
    column) cuts each run to those columns, by a table of the numpy form's ``searchsorted`` results
    for every column of the grid (a lookup instead of a bisection per run).

    Work arrays from the caller, reused across calls (fresh ones this size would be fresh pages, see
    :class:`tvpomdp_hil.model.CrossingScratch`): ``starts``, ``ends`` (at least ``n_actions · n_rows ·
    (n_out + 1)``) and ``touched`` (at least ``n_actions · n_rows``) all zero on entry, and left zero
    again; ``spans_buf`` (int, at least ``4 · K · W``) holds the rows' spans; the result is written to
    the front of ``out`` (at least its size), and that view returned.
    """
    nr = uc.size
    n_rad = radii.size
    cut = columns.size > 0
    n_out = columns.size if cut else nc
    # touched: the row blocks that any run starts or ends in
    K, W = du.size, wps.shape[0]
    n_res = n_actions * (pick_row.size if pick_row.size > 0 else nr * n_out)
    n_acc = n_actions * nr * (n_out + 1)
    if min(starts.size, ends.size) < n_acc or touched.size < n_actions * nr or out.size < n_res:
        raise ValueError("crossing_runs: work arrays smaller than the call needs")
    spans = spans_buf[: 4 * K * W].reshape((2, 2, K, W))
    # the column cut: the first output column at or after grid column j (j = 0..nc), and the number
    # of output columns at or before it (j = -1..nc-1, at j + 1): searchsorted left / right
    first_from = np.empty(nc + 1, np.int64)
    upto = np.empty(nc + 1, np.int64)
    if cut:
        for j in range(nc + 1):
            first_from[j] = _count_below(columns, j, False)
            upto[j] = _count_below(columns, j - 1, True)
    for w in range(W):
        uw = wps[w, 0]
        at_w = np.searchsorted(uc, uw)
        for k in range(K):
            spans[0, 0, k, w] = np.searchsorted(uc, uw - (fl[k] + 1.0) * c)
            spans[0, 1, k, w] = at_w
            spans[1, 0, k, w] = at_w
            spans[1, 1, k, w] = np.searchsorted(uc, uw - fl[k] * c)
    for i in range(n_rad):
        r = radii[i]
        for d in range(2):
            forward = d == 0
            for k in range(K):
                # the move's values as locals: the stores below may alias the inputs for all the
                # compiler knows, and would make it reload them per crossing
                fl_k, frac_k, du_k, dv_k, cu_k, cv_k, L_k = fl[k], frac[k], du[k], dv[k], cu[k], cv[k], L[k]
                ok_u_k, ok_v_k, off_u, off_v = ok_u[k], ok_v[k], seg_off[k, 0], seg_off[k, 1]
                w_k, block_k = weight[k], action[k] * nr
                for w in range(W):
                    uw, vw, value = wps[w, 0], wps[w, 1], wp_values[w]
                    for row in range(spans[d, 0, k, w], spans[d, 1, k, w]):
                        x = uw - uc[row]
                        if forward:
                            share = 1.0 if x <= fl_k * c + 1e-9 else frac_k
                        else:
                            share = -1.0 if x > (fl_k + 1.0) * c + 1e-9 else -(1.0 - frac_k)
                        if share == 0.0:
                            continue
                        lo, hi = _capsule(x - off_u, r, du_k, dv_k, cu_k, cv_k, L_k, ok_u_k, ok_v_k)
                        lo += off_v
                        hi += off_v
                        jl = math.ceil((vw - hi - v0) / c - 0.5 - 1e-9)
                        jh = math.floor((vw - lo - v0) / c - 0.5 + 1e-9)
                        j_lo = int(min(max(jl, 0.0), float(nc)))
                        j_hi = int(min(max(jh, -1.0), float(nc - 1)))
                        if not (j_lo <= j_hi and lo <= hi):
                            continue
                        val = w_k * share * value / n_rad
                        base = (block_k + row) * (n_out + 1)
                        if cut:
                            j_lo = first_from[j_lo]
                            j_hi = upto[j_hi + 1] - 1
                        starts[base + j_lo] += val
                        ends[base + j_hi + 1] += val
                        touched[base // (n_out + 1)] = True
    # every run closes inside its own row block, so one flat running sum fills them all; the spare
    # column of each row (where its last runs end) is left out of the result. A block no run touches
    # adds nothing: it holds the sum carried in (zero up to the rounding of the blocks before it).
    # The accumulators are zeroed behind the sum (only touched blocks hold anything)
    row = np.empty(n_out)
    n_pick = pick_row.size
    if n_pick > 0:
        res = out[: n_actions * n_pick]
        at_row = [np.flatnonzero(pick_row == r) for r in range(nr)]
    else:
        res = out[: n_actions * nr * n_out]
    acc = 0.0
    for b in range(n_actions * nr):
        if touched[b]:
            touched[b] = False
            i = b * (n_out + 1)
            for j in range(n_out + 1):
                acc += starts[i + j] - ends[i + j]
                starts[i + j] = 0.0
                ends[i + j] = 0.0
                if j < n_out:
                    row[j] = acc
        else:
            row[:] = acc
        if n_pick > 0:
            a, r = divmod(b, nr)
            for p in at_row[r]:
                res[a * n_pick + p] = row[pick_col[p]]
        else:
            res[b * n_out : (b + 1) * n_out] = row
    return res


@njit(cache=True)
def bilinear_splat(f: np.ndarray, w: np.ndarray, na: int, nc: int) -> np.ndarray:
    """Masses ``w`` at fractional cell indices ``f`` ``(n, 2)`` (clipped to the ``na × nc`` grid) split
    bilinearly onto its cells, flat ``(na·nc,)``: corner by corner, each corner's shares summed in a
    zeroed array in input order and then added, as the four ``bincount`` calls of the numpy form do
    (``tests/test_kernels.py``)."""
    n = w.size
    size = na * nc
    out = np.zeros(size)
    part = np.empty(size)
    for corner in range(4):
        ai, aj = corner % 2, corner // 2
        part[:] = 0.0
        for t in range(n):
            fi = min(max(f[t, 0], 0.0), na - 1.0)
            fj = min(max(f[t, 1], 0.0), nc - 1.0)
            bi, bj = math.floor(fi), math.floor(fj)
            ri, rj = fi - bi, fj - bj
            si = ri if ai == 1 else 1.0 - ri
            sj = rj if aj == 1 else 1.0 - rj
            ii = min(int(bi) + ai, na - 1)
            jj = min(int(bj) + aj, nc - 1)
            part[ii * nc + jj] += w[t] * (si * sj)
        for i in range(size):
            out[i] += part[i]
    return out


@njit(cache=True)
def cell_distances(
    u: np.ndarray, v: np.ndarray, axes: np.ndarray, origin: np.ndarray, targets: np.ndarray
) -> np.ndarray:
    """Distance (m) from each cell centre ``(u[i], v[j])`` of a grid in a frame (rows of ``axes``: its
    ``e_u``, ``e_v`` in ENU; ``origin`` ENU) to its row's ENU point ``targets[i]``, flat ``(len(u)·len(v),)``:
    the centre in ENU as :meth:`~tvpomdp_hil.model.LegFrame.to_enu` gives it (to rounding: no fused
    multiply-add here), then ``hypot``."""
    nu, nv = u.size, v.size
    out = np.empty(nu * nv)
    for i in range(nu):
        ue, un = u[i] * axes[0, 0], u[i] * axes[0, 1]
        for j in range(nv):
            e = (ue + v[j] * axes[1, 0]) + origin[0]
            n = (un + v[j] * axes[1, 1]) + origin[1]
            out[i * nv + j] = math.hypot(e - targets[i, 0], n - targets[i, 1])
    return out


@njit(cache=True)
def csr_mix(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``A @ x`` for a CSR matrix ``A`` (its ``indptr``, ``indices``, ``data``) and a dense ``x`` ``(n, m)``:
    each output row summed over the row's entries in their stored order, as scipy's ``csr_matvecs``
    does, without its call overhead (the crossing rewards' action mix, a few µs of work)."""
    n_rows, m = indptr.size - 1, x.shape[1]
    out = np.zeros((n_rows, m))
    for i in range(n_rows):
        oi = out[i]
        for jj in range(indptr[i], indptr[i + 1]):
            a = data[jj]
            xj = x[indices[jj]]
            for c in range(m):
                oi[c] += a * xj[c]
    return out


@njit(cache=True)
def backup_max(
    W: np.ndarray, interior: np.ndarray, cells: np.ndarray, move_off: np.ndarray, move_w: np.ndarray,
    move_n: np.ndarray, idx: np.ndarray, coef: np.ndarray, rn: np.ndarray, rd: np.ndarray, rows: np.ndarray,
    T: float,
) -> np.ndarray:
    """One backup's best action at the interior cells ``cells`` (sorted), ``(len(cells),)``:
    ``max_a [T·rn[rows[a], s] + (1−T)·rd[rows[a], s] + Σ_k coef[a,k]·Y[idx[a,k], s]]`` with ``Y[m, s]``
    move ``m``'s gather ``Σ_e move_w[m,e]·W[interior[s] + move_off[m,e]]`` from the padded values ``W``.
    Each sum is formed term by term in the order of the sparse product and the numpy mix it
    replaces (``tests/test_kernels.py``).

    The work runs by runs of cells consecutive in a window row (consecutive padded cells too):
    every move's gather and every action's mix of one run, so that what a run touches stays in the
    first-level cache. The loops index slices (non-negative indices, which numba need not wrap, so
    LLVM vectorises them), and a move of 4 entries and an action of 3 moves (the shipped profiles')
    sum all their terms in one pass, in the same order."""
    M = move_off.shape[0]
    n = cells.size
    A, K = idx.shape
    # the runs first, to size the per-run buffers
    starts = np.empty(n + 1, np.int64)
    n_runs, longest, t0 = 0, 0, 0
    while t0 < n:
        t1 = t0 + 1
        while t1 < n and cells[t1] == cells[t1 - 1] + 1 and interior[cells[t1]] == interior[cells[t1 - 1]] + 1:
            t1 += 1
        starts[n_runs] = t0
        n_runs += 1
        longest = max(longest, t1 - t0)
        t0 = t1
    starts[n_runs] = n
    Y = np.empty((M, longest))
    q = np.empty(longest)
    out = np.empty(n)
    tc = 1.0 - T
    for r in range(n_runs):
        t0, t1 = starts[r], starts[r + 1]
        L = t1 - t0
        b = interior[cells[t0]]
        s0 = cells[t0]
        for m in range(M):
            ym = Y[m, :L]
            if move_n[m] == 4:
                w0, w1, w2, w3 = move_w[m, 0], move_w[m, 1], move_w[m, 2], move_w[m, 3]
                g0 = W[b + move_off[m, 0] : b + move_off[m, 0] + L]
                g1 = W[b + move_off[m, 1] : b + move_off[m, 1] + L]
                g2 = W[b + move_off[m, 2] : b + move_off[m, 2] + L]
                g3 = W[b + move_off[m, 3] : b + move_off[m, 3] + L]
                for j in range(L):
                    ym[j] = (((0.0 + w0 * g0[j]) + w1 * g1[j]) + w2 * g2[j]) + w3 * g3[j]
                continue
            ym[:] = 0.0
            for e in range(move_n[m]):
                w, o = move_w[m, e], b + move_off[m, e]
                src = W[o : o + L]
                for j in range(L):
                    ym[j] += w * src[j]
        o_r = out[t0:t1]
        qr = q[:L]
        for a in range(A):
            ra = rows[a]
            rna = rn[ra, s0 : s0 + L]
            rda = rd[ra, s0 : s0 + L]
            if K == 3:
                c0, c1, c2 = coef[a, 0], coef[a, 1], coef[a, 2]
                y0, y1, y2 = Y[idx[a, 0], :L], Y[idx[a, 1], :L], Y[idx[a, 2], :L]
                if a == 0:
                    for j in range(L):
                        o_r[j] = (((T * rna[j] + tc * rda[j]) + c0 * y0[j]) + c1 * y1[j]) + c2 * y2[j]
                else:
                    for j in range(L):
                        o_r[j] = max(o_r[j], (((T * rna[j] + tc * rda[j]) + c0 * y0[j]) + c1 * y1[j]) + c2 * y2[j])
                continue
            for j in range(L):
                qr[j] = T * rna[j] + tc * rda[j]
            for k in range(K):
                ck = coef[a, k]
                yk = Y[idx[a, k], :L]
                for j in range(L):
                    qr[j] += ck * yk[j]
            if a == 0:
                o_r[:] = qr
            else:
                for j in range(L):
                    o_r[j] = max(o_r[j], qr[j])
    return out


@njit(cache=True)
def segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For points ``p`` ``(N, 2)`` and segments ``a → b`` ``(M ≥ 1, 2)``: each point's distance to the
    nearest segment, that segment (the first of equal ones) and its parameter ``t`` there. Per
    element the arithmetic of the numpy form (``tests/test_kernels.py``), one pass over the pairs
    instead of five ``(N, M)`` arrays."""
    N, M = p.shape[0], a.shape[0]
    abx = np.empty(M)
    aby = np.empty(M)
    l2 = np.empty(M)
    for k in range(M):
        abx[k] = b[k, 0] - a[k, 0]
        aby[k] = b[k, 1] - a[k, 1]
        l2[k] = max(abx[k] * abx[k] + aby[k] * aby[k], 1e-18)
    dist = np.empty(N)
    seg = np.empty(N, np.int64)
    par = np.empty(N)
    for i in range(N):
        best, best_k, best_t = np.inf, 0, 0.0
        for k in range(M):
            apx = p[i, 0] - a[k, 0]
            apy = p[i, 1] - a[k, 1]
            t = min(max((apx * abx[k] + apy * aby[k]) / l2[k], 0.0), 1.0)
            dx = apx - t * abx[k]
            dy = apy - t * aby[k]
            d2 = dx * dx + dy * dy
            if d2 < best or k == 0:
                best, best_k, best_t = d2, k, t
        dist[i] = math.sqrt(best)
        seg[i] = best_k
        par[i] = best_t
    return dist, seg, par


@njit(cache=True)
def band_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray, hw: np.ndarray) -> np.ndarray:
    """For points ``p`` ``(N, 2)`` and segments ``a → b`` ``(M ≥ 1, 2)`` of half-widths ``hw``: each
    point's ``min_k (d_k − hw_k)``, ``d_k`` its distance to segment ``k`` (``hypot``, as the numpy form)."""
    N, M = p.shape[0], a.shape[0]
    out = np.empty(N)
    for i in range(N):
        best = np.inf
        for k in range(M):
            abx = b[k, 0] - a[k, 0]
            aby = b[k, 1] - a[k, 1]
            l2 = max(abx * abx + aby * aby, 1e-18)
            apx = p[i, 0] - a[k, 0]
            apy = p[i, 1] - a[k, 1]
            t = min(max((apx * abx + apy * aby) / l2, 0.0), 1.0)
            e = math.hypot(apx - t * abx, apy - t * aby) - hw[k]
            if e < best or k == 0:
                best = e
        out[i] = best
    return out


EMPTY = 1 << 40  # an empty row's interval: [EMPTY, -EMPTY]


@njit(cache=True)
def row_hull(at: np.ndarray, pw: int, ph: int) -> tuple[np.ndarray, np.ndarray]:
    """Per row of a padded grid (``ph`` rows of ``pw``), the least and greatest column among the flat
    cells ``at``; ``[EMPTY, -EMPTY]`` for a row without any."""
    lo = np.full(ph, EMPTY)
    hi = np.full(ph, -EMPTY)
    for x in at:
        r, c = divmod(x, pw)
        lo[r] = min(lo[r], c)
        hi[r] = max(hi[r], c)
    return lo, hi


@njit(cache=True)
def dilate_rows(lo: np.ndarray, hi: np.ndarray, reach: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row intervals grown by a move reach (rows ``(di, dj_min, dj_max)``): per row, the hull of every
    cell a move from a cell of the intervals lands on (rows outside the grid dropped)."""
    ph = lo.size
    new_lo = np.full(ph, EMPTY)
    new_hi = np.full(ph, -EMPTY)
    for r in range(ph):
        if lo[r] > hi[r]:
            continue
        for i in range(reach.shape[0]):
            t = r + reach[i, 0]
            if 0 <= t < ph:
                new_lo[t] = min(new_lo[t], lo[r] + reach[i, 1])
                new_hi[t] = max(new_hi[t], hi[r] + reach[i, 2])
    return new_lo, new_hi


@njit(cache=True)
def backup_cells(lo: np.ndarray, hi: np.ndarray, margin: int, na: int, nc: int, skip: np.ndarray) -> np.ndarray:
    """The interior cells (flat ``i·nc + j``, increasing) inside the padded row intervals ``[lo, hi]``
    and not ``skip`` (flat over the interior), for a window of ``na × nc`` inside a margin."""
    out = np.empty(na * nc, np.int64)
    n = 0
    for i in range(na):
        r = i + margin
        j0 = max(lo[r] - margin, 0)
        j1 = min(hi[r] - margin, nc - 1)
        for j in range(j0, j1 + 1):
            s = i * nc + j
            if not skip[s]:
                out[n] = s
                n += 1
    return out[:n]


@njit(cache=True)
def root_values(
    W1: np.ndarray, p: np.ndarray, n_off: np.ndarray, n_w: np.ndarray, d_off: np.ndarray, d_w: np.ndarray,
    rn: np.ndarray, rd: np.ndarray, T0: float, done: np.ndarray, weights: np.ndarray,
) -> np.ndarray:
    """QMDP's root value of every action, ``(A,)``: ``Σ_k weights[k] · [T0·(rn[a,k] + Σ_e n_w[a,e]·W1[p[k] +
    n_off[a,e]]) + (1−T0)·(rd[a,k] + Σ_e d_w[a,e]·W1[p[k] + d_off[a,e]])]`` over the support cells ``p``
    (padded flat), a cell that is ``done`` adding 0. The stencils' zero-weight padding adds 0."""
    A = n_off.shape[0]
    K = p.size
    out = np.zeros(A)
    tc = 1.0 - T0
    for a in range(A):
        acc = 0.0
        for k in range(K):
            if done[k]:
                continue
            b = p[k]
            wn = 0.0
            for e in range(n_off.shape[1]):
                wn += n_w[a, e] * W1[b + n_off[a, e]]
            wd = 0.0
            for e in range(d_off.shape[1]):
                wd += d_w[a, e] * W1[b + d_off[a, e]]
            acc += (T0 * (rn[a, k] + wn) + tc * (rd[a, k] + wd)) * weights[k]
        out[a] = acc
    return out


@njit(cache=True)
def push_mass(
    b: np.ndarray, live: np.ndarray, n_off: np.ndarray, n_w: np.ndarray, n_cnt: np.ndarray, d_off: np.ndarray,
    d_w: np.ndarray, d_cnt: np.ndarray, a: int, T: float,
) -> np.ndarray:
    """TA-PBVI's push of the padded belief ``b`` by action ``a`` under ``T``: the live cells' mass moved
    by the nominal kernel (share ``T``) and the deviated one (``1 − T``), the rest left in place. Each
    kernel's moved mass is summed in a zero array first, cell by cell and entry by entry (the order
    of the ``bincount`` it replaces), then added."""
    P = b.size
    out = np.empty(P)
    n_src = 0
    src = np.empty(P, np.int64)
    for i in range(P):
        out[i] = b[i] * (0.0 if live[i] else 1.0)
        if live[i] and b[i] != 0.0:
            src[n_src] = i
            n_src += 1
    for kind in range(2):
        scale = T if kind == 0 else 1.0 - T
        if scale == 0.0:
            continue
        off = n_off if kind == 0 else d_off
        w = n_w if kind == 0 else d_w
        k = n_cnt[a] if kind == 0 else d_cnt[a]
        sw = np.empty(k)
        for e in range(k):
            sw[e] = scale * w[a, e]
        moved = np.zeros(P)
        for t in range(n_src):
            s = src[t]
            for e in range(k):
                moved[s + off[a, e]] += b[s] * sw[e]
        for i in range(P):
            out[i] += moved[i]
    return out


@njit(cache=True)
def observation_scores(
    pred: np.ndarray, G: np.ndarray, obs_off: np.ndarray, obs_w: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The observations reachable from the predicted padded belief ``pred`` (a fix's cell ``s' + off``,
    clipped to the grid) and ``P(o)·b^{a,o}·α_j`` for each row ``j`` of ``G``: ``(n_o,)``, ``(J, n_o)``;
    each sum over cells and stencil entries in that order (the ``bincount`` order it replaces)."""
    P = pred.size
    J = G.shape[0]
    total = np.zeros(P)
    acc = np.zeros((J, P))
    for x in range(P):
        px = pred[x]
        if px == 0.0:
            continue
        for e in range(obs_off.size):
            o = min(max(x + obs_off[e], 0), P - 1)
            w = px * obs_w[e]
            total[o] += w
            for j in range(J):
                acc[j, o] += G[j, x] * w
    obs = np.flatnonzero(total)
    scores = np.empty((J, obs.size))
    for j in range(J):
        for i in range(obs.size):
            scores[j, i] = acc[j, obs[i]]
    return obs, scores


@njit(cache=True)
def _block_sum(a: np.ndarray, lo: int, n: int) -> float:
    """numpy's pairwise sum of ``a[lo:lo+n]`` for ``n ≤ 128``: 8 partial sums, then the remainder."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r = a[lo : lo + 8].copy()
    i = 8
    while i < n - (n % 8):
        for j in range(8):
            r[j] += a[lo + i + j]
        i += 8
    res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True)
def _pairwise_sum(a: np.ndarray, lo: int, n: int) -> float:
    """numpy's pairwise sum of ``a[lo:lo+n]``: blocks of up to 128 (:func:`_block_sum`), halves (rounded
    down to a multiple of 8) above, added left + right. The halving runs on an explicit stack
    (numba's cache does not keep self-recursive functions reliably)."""
    if n <= 128:
        return _block_sum(a, lo, n)
    t_lo = np.empty(128, np.int64)
    t_n = np.empty(128, np.int64)
    t_join = np.zeros(128, np.bool_)
    results = np.empty(128)
    top, n_res = 0, 0
    t_lo[0], t_n[0] = lo, n
    top = 1
    while top > 0:
        top -= 1
        start, m, join = t_lo[top], t_n[top], t_join[top]
        if join:
            right = results[n_res - 1]
            left = results[n_res - 2]
            n_res -= 2
            results[n_res] = left + right
            n_res += 1
        elif m <= 128:
            results[n_res] = _block_sum(a, start, m)
            n_res += 1
        else:
            m2 = m // 2
            m2 -= m2 % 8
            t_lo[top], t_n[top], t_join[top] = start, m, True
            t_lo[top + 1], t_n[top + 1], t_join[top + 1] = start + m2, m - m2, False
            t_lo[top + 2], t_n[top + 2], t_join[top + 2] = start, m2, False
            top += 3
    return results[0]


@njit(cache=True)
def observed_value(
    G: np.ndarray, best: np.ndarray, obs: np.ndarray, obs_off: np.ndarray, obs_w: np.ndarray, live: np.ndarray
) -> np.ndarray:
    """TA-PBVI's ``Z(s') = Σ_e obs_w[e]·G[best[o_e], s']`` (``o_e = s' + obs_off[e]`` clipped to the grid)
    at the live cells from which a reached observation ``obs`` is observable, ``G[0]`` elsewhere; each
    sum as numpy's ``sum(axis=1)`` forms it (its pairwise sum, :func:`_pairwise_sum`)."""
    P = G.shape[1]
    Z = G[0].copy()
    near = np.zeros(P, np.bool_)
    for o in obs:
        for e in range(obs_off.size):
            s = o - obs_off[e]
            if 0 <= s < P and live[s]:
                near[s] = True
    n = obs_off.size
    terms = np.empty(n)
    for s in range(P):
        if not near[s]:
            continue
        for e in range(n):
            terms[e] = obs_w[e] * G[best[min(max(s + obs_off[e], 0), P - 1)], s]
        Z[s] = _pairwise_sum(terms, 0, n)
    return Z


def warm_up() -> None:
    """Load every kernel from numba's cache (compile it, without one) for the argument types the
    planners pass: called by the planners' ``reset``, so that a mission's first decision does not
    pay it. Calls each on a few cells of zeros (C-contiguous float64 / int64 / bool arrays, Python
    ``int`` and ``float`` scalars, as the planners' own calls)."""
    f, i, b = np.zeros(4), np.zeros(4, np.int64), np.zeros(4, np.bool_)
    f2, i2 = np.zeros((2, 2)), np.zeros((2, 2), np.int64)
    crossing_runs(  # work arrays sized for these 4 rows, 1 action, 4 columns, 4 picks, 4 moves, 2 waypoints
        f, f, f, f, f, f, f, f, b, b, f2, f, f, i[:2], f, f2, 0.0, 1.0, 2, 1, i, i, i,
        np.zeros(20), np.zeros(20), np.zeros(4, np.bool_), np.empty(16), np.empty(32, np.int64),
    )
    backup_max(f, i, i[:1], i2, f2, i[:2], i2, f2, f2, f2, i[:2], 0.5)
    lo, hi = row_hull(i[:1], 2, 2)
    lo, hi = dilate_rows(lo, hi, np.zeros((1, 3), np.int64))
    backup_cells(lo, hi, 0, 2, 2, b)
    root_values(f, i[:1], i2, f2, i2, f2, f2, f2, 0.5, b[:1], f[:1])
    push_mass(f, b, i2, f2, i[:2], i2, f2, i[:2], 0, 0.5)
    observation_scores(f, f2, i[:1], f[:1])
    observed_value(f2, i, i[:1], i[:1], f[:1], b)
    segment_distance(f2, f2[:1], f2[1:])
    bilinear_splat(f2, f[:2], 2, 2)
    cell_distances(f[:2], f[:2], f2, f[:2], f2)
    i32 = np.zeros(2, np.int32)  # scipy's CSR index arrays
    csr_mix(i32, i32[:1], f[:1], f2)
    band_distance(f2, f2[:1], f2[1:], f[:1])
