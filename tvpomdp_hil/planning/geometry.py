"""Mission geometry the planner evaluates on each decision's grid: cross-track, remaining path, corridor."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..missions import Mission

__all__ = ["PathGeometry", "PathMetrics", "bilinear_upsample_matrix", "simplify_polyline"]


@dataclass(frozen=True)
class PathMetrics:
    """Per point: distance to the remaining path (m), path length left to the goal (m), and distance
    outside ``H_safe`` (m, 0 inside; all zero for missions without a corridor)."""

    cross_track_m: np.ndarray
    remaining_m: np.ndarray
    outside_m: np.ndarray
    corridor_m: np.ndarray | None = None  # distance to the corridor centreline (None: no corridor)


def _segment_distance(
    points: np.ndarray, a: np.ndarray, b: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For points ``(P, 2)`` and segments ``(M, 2)``: min distance, the nearest segment, its parameter t
    (:func:`tvpomdp_hil.kernels.segment_distance`, compiled: one pass over the pairs)."""
    from ..kernels import segment_distance  # imported here: only planners pay numba's import

    return segment_distance(*(np.ascontiguousarray(x, dtype=float) for x in (points, a, b)))


def _centre_distance(a: np.ndarray, b: np.ndarray, centre: np.ndarray) -> np.ndarray:
    ab = b - a
    l2 = np.maximum(np.sum(ab * ab, axis=1), 1e-18)
    t = np.clip(np.sum((centre - a) * ab, axis=1) / l2, 0.0, 1.0)
    return np.linalg.norm(centre - (a + t[:, None] * ab), axis=1)


def _near(a: np.ndarray, b: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    """Segments that can be nearest for some point within ``radius`` of ``centre``.

    A point ``p`` there has its nearest segment within ``d(p, path) ≤ radius + d(centre, path)`` of
    itself, hence within ``2·radius + d(centre, path)`` of the centre.
    """
    dist = _centre_distance(a, b, centre)
    return np.flatnonzero(dist <= 2.0 * radius + float(dist.min(initial=np.inf)))


def bilinear_upsample_matrix(n_fine: int, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """Coarse sample indices (every ``stride``-th, plus the last) and the ``(n_fine, n_coarse)`` linear
    interpolation matrix from them back to all ``n_fine`` indices."""
    idx = np.unique(np.concatenate([np.arange(0, n_fine, stride), [n_fine - 1]]))
    M = np.zeros((n_fine, idx.size))
    k = (
        np.clip(np.searchsorted(idx, np.arange(n_fine), side="right") - 1, 0, idx.size - 2)
        if idx.size > 1
        else None
    )
    if k is None:
        M[:, 0] = 1.0
        return idx, M
    x = np.arange(n_fine)
    f = (x - idx[k]) / (idx[k + 1] - idx[k])
    M[x, k] = 1.0 - f
    M[x, k + 1] += f
    return idx, M


def simplify_polyline(points: np.ndarray, tolerance_m: float) -> np.ndarray:
    """Douglas–Peucker: a sub-polyline within ``tolerance_m`` of ``points`` (ends kept)."""
    p = np.asarray(points, float)
    if p.shape[0] <= 2:
        return p
    keep = np.zeros(p.shape[0], bool)
    keep[[0, -1]] = True
    stack = [(0, p.shape[0] - 1)]
    while stack:
        i, j = stack.pop()
        if j <= i + 1:
            continue
        d, _, _ = _segment_distance(p[i + 1 : j], p[i : i + 1], p[j : j + 1])
        k = int(np.argmax(d))
        if d[k] > tolerance_m:
            keep[i + 1 + k] = True
            stack += [(i, i + 1 + k), (i + 1 + k, j)]
    return p[keep]


class PathGeometry:
    """The mission's waypoint polyline (start → waypoints → goal) and corridor, for fast local queries.

    The corridor centreline is simplified to within ``corridor_tolerance_m`` (Douglas–Peucker), so
    ``H_safe`` here agrees with :meth:`~tvpomdp_hil.missions.Mission.in_safe` to that distance; one
    whose segments have their own half-widths is kept as it is.
    """

    def __init__(self, mission: Mission, corridor_tolerance_m: float = 0.01) -> None:
        pts = np.vstack([np.asarray(mission.start, float)[None, :], np.asarray(mission.waypoints, float)])
        self._a = pts[:-1]
        self._b = pts[1:]
        seg = np.linalg.norm(self._b - self._a, axis=1)
        self._len = seg
        self._cum = np.concatenate([[0.0], np.cumsum(seg)])  # path length at the start of each segment
        self.total_m = float(self._cum[-1])
        wp_seg = seg[1:] if seg.size > 1 else seg
        self.mean_spacing_m = float(np.mean(wp_seg)) if wp_seg.size else 1.0
        c = mission.corridor_centerline
        self._chw: np.ndarray | None = None  # per segment half-widths, when they differ (a fork corridor)
        if c is not None and mission.corridor_half_widths_m is not None:
            self._chw = mission.segment_half_widths()  # kept as they are: simplifying would merge widths
        elif c is not None:
            c = simplify_polyline(c, corridor_tolerance_m)
        self._ca = None if c is None else np.asarray(c[:-1], float)
        self._cb = None if c is None else np.asarray(c[1:], float)
        self.half_width_m = float(mission.corridor_half_width_m)

    def station_m(self, index: int) -> float:
        """Path length from the start to waypoint ``index``."""
        return float(self._cum[index + 1])

    @property
    def stations_m(self) -> np.ndarray:
        """Path length from the start to every waypoint, ``(N,)``."""
        return self._cum[1:].copy()

    def metrics(
        self,
        points_enu: np.ndarray,
        next_index: int,
        centre: np.ndarray,
        radius: float,
        corridor: bool = True,
        through_index: int | None = None,
    ) -> PathMetrics:
        """Metrics for points within ``radius`` of ``centre``, using the path from the leg to ``next_index`` on.

        ``through_index`` ends that path at the leg into that waypoint (``None``: at the goal), so a
        later part of a mission that comes back near the window (a square, an out-and-back) is not
        mistaken for progress. ``corridor=False`` skips the corridor distance (``outside_m`` is then
        zero)."""
        p = np.asarray(points_enu, float).reshape(-1, 2)
        first = min(max(next_index, 0), self._a.shape[0] - 1)
        end = self._a.shape[0] if through_index is None else min(max(through_index, first) + 1, self._a.shape[0])
        a, b = self._a[first:end], self._b[first:end]
        sel = _near(a, b, centre, radius)
        if sel.size == 0:
            sel = np.arange(min(a.shape[0], 4))
        dist, m, t = _segment_distance(p, a[sel], b[sel])
        k = first + sel[m]
        remaining = self.total_m - (self._cum[k] + t * self._len[k])
        if self._ca is None or not corridor:
            return PathMetrics(dist, np.maximum(remaining, 0.0), np.zeros_like(dist))
        cs = _near(self._ca, self._cb, centre, radius)
        if cs.size == 0:
            cs = np.arange(self._ca.shape[0])
        if self._chw is None:
            cd, _, _ = _segment_distance(p, self._ca[cs], self._cb[cs])
        else:
            cd = self._band_distance(p, cs)
        return PathMetrics(dist, np.maximum(remaining, 0.0), np.maximum(cd - self.half_width_m, 0.0), cd)

    def _band_distance(self, p: np.ndarray, cs: np.ndarray) -> np.ndarray:
        """For a corridor whose segments have their own half-widths: ``min_s (d_s − w_s) + w`` over the
        segments ``cs``, with ``w`` the mission's :attr:`half_width_m` — the distance a uniform corridor of
        half-width ``w`` would report, so ``corridor_m − w`` is how far outside every band a point is."""
        from ..kernels import band_distance  # compiled (one pass over the pairs); only planners import it

        a, b, hw = (np.ascontiguousarray(x, dtype=float) for x in (self._ca[cs], self._cb[cs], self._chw[cs]))
        return band_distance(np.ascontiguousarray(p, dtype=float), a, b, hw) + self.half_width_m
