"""Shortest in-corridor distance to the goal: the rover's value-to-go for the paper's *shortest route*.

The paper's rover task is the shortest route from start to goal without leaving ``H_safe``. The
distance along the corridor's centreline (what the planner's value-to-go uses by default) does not
reward a line nearer the inner edge of a bend, so it leaves the planner nothing to trade against the
risk of a slip carrying it out. :class:`CorridorGeodesic` tabulates, once per mission, the geodesic
distance (m) from every point of a grid over the corridor to the goal, through ``H_safe`` only
(Dijkstra on the grid graph, :func:`scipy.sparse.csgraph.dijkstra`); a point outside ``H_safe`` gets the
distance of the nearest point inside plus the straight distance to it
(:func:`scipy.ndimage.distance_transform_edt`). Queries interpolate bilinearly.

Accuracy: the graph joins each cell to its 16 neighbours (steps (1,0), (1,1), (2,1) and their
mirrors), whose path lengths exceed the Euclidean distance by at most 2.7 % (the worst direction
lies between two of them); cells are ``cell_m`` (default 0.25 m) apart. Pure: no I/O.
"""

from __future__ import annotations

import numpy as np
import scipy.ndimage as ndi
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from ..missions import Mission
from .geometry import simplify_polyline

__all__ = ["CorridorGeodesic"]

_STEPS = ((1, 0), (0, 1), (1, 1), (1, -1), (2, 1), (1, 2), (2, -1), (1, -2))


def _inside(mission: Mission, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """``(len(xs), len(ys))`` bool: the grid point lies in ``H_safe`` (within the half-width of some
    centreline segment, as :meth:`~tvpomdp_hil.missions.Mission.in_safe`), each segment tested only
    on the grid points of its bounding box grown by its half-width."""
    if mission.corridor_half_widths_m is None:
        c = simplify_polyline(np.asarray(mission.corridor_centerline, float), 0.01)
        widths = np.full(len(c) - 1, float(mission.corridor_half_width_m))
    else:  # segments with their own half-widths (a fork corridor): each band on its own
        c = np.asarray(mission.corridor_centerline, float)
        widths = mission.segment_half_widths()
    inside = np.zeros((xs.size, ys.size), bool)
    for a, b, w in zip(c[:-1], c[1:], widths, strict=True):
        lo, hi = np.minimum(a, b) - w, np.maximum(a, b) + w
        i0, i1 = np.searchsorted(xs, lo[0]), np.searchsorted(xs, hi[0], side="right")
        j0, j1 = np.searchsorted(ys, lo[1]), np.searchsorted(ys, hi[1], side="right")
        if i0 >= i1 or j0 >= j1:
            continue
        px, py = xs[i0:i1, None] - a[0], ys[None, j0:j1] - a[1]
        ab = b - a
        t = np.clip((px * ab[0] + py * ab[1]) / max(float(ab @ ab), 1e-18), 0.0, 1.0)
        blk = (px - t * ab[0]) ** 2 + (py - t * ab[1]) ** 2
        inside[i0:i1, j0:j1] |= blk <= w * w
    return inside


class CorridorGeodesic:
    """Geodesic distance (m) to the goal through ``H_safe`` of a corridor mission (module docstring).

    ``pad_m``: how far beyond the corridor the table reaches; beyond it a query adds its straight
    distance to the table's edge.
    """

    def __init__(self, mission: Mission, cell_m: float = 0.25, pad_m: float = 30.0) -> None:
        if mission.corridor_centerline is None:
            raise ValueError("the geodesic value-to-go needs a corridor mission")
        if not cell_m > 0.0:
            raise ValueError(f"cell_m must be positive, got {cell_m}")
        c = np.asarray(mission.corridor_centerline, float)
        hw = mission.segment_half_widths()
        margin = float(hw.max()) + float(pad_m)
        self.origin = c.min(axis=0) - margin
        self.cell_m = float(cell_m)
        nx, ny = (np.ceil((c.max(axis=0) + margin - self.origin) / cell_m).astype(int) + 1).tolist()
        xs = self.origin[0] + cell_m * np.arange(nx)
        ys = self.origin[1] + cell_m * np.arange(ny)
        inside = _inside(mission, xs, ys)
        goal = np.asarray(mission.waypoints[-1], float)
        gi, gj = np.round((goal - self.origin) / cell_m).astype(int)
        if not inside[gi, gj]:
            raise ValueError(f"the goal {goal.tolist()} is not inside the corridor")
        self.inside = inside
        node = np.full((nx, ny), -1, np.int64)
        node[inside] = np.arange(int(inside.sum()))
        rows, cols, lens = [], [], []
        for di, dj in _STEPS:
            a = node[max(0, -di) : nx - max(0, di), max(0, -dj) : ny - max(0, dj)]
            b = node[max(0, di) : nx + min(0, di) or None, max(0, dj) : ny + min(0, dj) or None]
            ok = (a >= 0) & (b >= 0)
            rows.append(a[ok])
            cols.append(b[ok])
            lens.append(np.full(int(ok.sum()), cell_m * float(np.hypot(di, dj))))
        n = int(inside.sum())
        graph = sp.csr_matrix((np.concatenate(lens), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
        d_in = dijkstra(graph, directed=False, indices=int(node[gi, gj]))
        d_in += float(np.hypot(*(goal - (self.origin + cell_m * np.array([gi, gj])))))
        # outside: the nearest inside cell's distance plus the way to it
        dist, (ni, nj) = ndi.distance_transform_edt(~inside, sampling=cell_m, return_indices=True)
        table = d_in[node[ni, nj]] + dist
        if not np.all(np.isfinite(table)):
            raise ValueError("part of the corridor is not connected to the goal")
        self.table = table

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Distance (m) to the goal from each point ``(..., 2)`` (ENU, m)."""
        p = np.asarray(points, float)
        flat = p.reshape(-1, 2)
        g = (flat - self.origin) / self.cell_m
        hi = np.array(self.table.shape, float) - 1.0
        gc = np.clip(g, 0.0, hi)
        val = ndi.map_coordinates(self.table, gc.T, order=1, mode="nearest")
        val = val + np.hypot(*((g - gc) * self.cell_m).T)
        return val.reshape(p.shape[:-1])

    def descent_bearing(self, point: np.ndarray, radius_m: float = 3.0, n_dirs: int = 72) -> float:
        """Bearing (rad, ENU) of the shortest route from ``point`` on: the direction, out of ``n_dirs``
        evenly spaced ones, in which the distance to the goal falls most over ``radius_m``."""
        phi = np.linspace(-np.pi, np.pi, n_dirs, endpoint=False)
        ring = np.asarray(point, float)[None, :] + radius_m * np.column_stack([np.cos(phi), np.sin(phi)])
        return float(phi[int(np.argmin(self(ring)))])

