"""Missions in the local ENU frame (metres): the paper's built-in ones, generated deterministically.

- ``track``: the USV's ordered waypoints (150 in the paper) along a sinuous line, then a final goal;
  ``skip_missed`` forfeits a waypoint once its station is crossed without reaching it
  (:class:`Mission`).
- ``corridor``: the rover's start → goal run inside a safe corridor ``H_safe`` of given width around
  a centreline (``shape``: one S-bend, a zig-zag of straight legs, a meander of semicircles, or a
  chain of forks, each a narrow straight channel beside a wide longer detour, whose centreline
  segments carry their own half-widths); everything else is ``H_unsafe``. ``value_to_go`` says what the rover planner steers by: the path
  length along the guidance waypoints (``"centreline"``, the default), the shortest route through
  ``H_safe`` (``"geodesic"``, :mod:`tvpomdp_hil.planning.geodesic`) or the expected return to go of
  the rover's MDP under ``T̂`` over the whole corridor (``"risk"``, :mod:`tvpomdp_hil.planning.risk_to_go`).

Pure geometry; reading and writing mission files (QGC ``.plan``, WPL 110) lives with the edges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import Table
from .errors import ConfigError


@dataclass(frozen=True)
class Mission:
    """Waypoints to visit in order (the last is the goal) and, for corridor missions, ``H_safe``."""

    kind: str
    waypoints: np.ndarray  # (N, 2) east, north in metres
    start: np.ndarray  # (2,)
    corridor_centerline: np.ndarray | None = None  # (M, 2)
    corridor_half_width_m: float = 0.0
    # the rover planner's distance-to-go in a corridor: "centreline" (path length along the guidance
    # waypoints), "geodesic" (shortest route through H_safe, planning/geodesic.py) or "risk" (the rover
    # MDP's expected return to go under T̂, planning/risk_to_go.py; goal-only, as geodesic)
    value_to_go: str = "centreline"
    # per centreline segment, its own half-width (m); None: every segment has corridor_half_width_m.
    # H_safe is then the union of the segments' bands (a fork's channel narrower than its detour)
    corridor_half_widths_m: np.ndarray | None = None
    # what the planner's action courses are relative to: "route" (the shortest route's direction in
    # geodesic mode, the guidance leg otherwise) or "leg" (the guidance leg always: a fork's detour
    # leaves the shortest route square, which a frame that turns with that route could not follow)
    frame: str = "route"
    # the scoring rule for a waypoint passed without being reached: False (the default), missed only
    # once the vehicle is past it by more than the reach radius (until then the controller turns back
    # to it); True, forfeited as soon as its station is crossed ("in order" as increasing index: never
    # turned back to, later ones still count). The goal is never skipped.
    skip_missed: bool = False

    def __post_init__(self) -> None:
        if self.value_to_go not in VALUE_TO_GO:
            raise ValueError(f"value_to_go must be one of {VALUE_TO_GO}, got {self.value_to_go!r}")
        if self.frame not in FRAMES:
            raise ValueError(f"frame must be one of {FRAMES}, got {self.frame!r}")
        if self.corridor_half_widths_m is not None:
            hw = np.asarray(self.corridor_half_widths_m, dtype=float)
            c = self.corridor_centerline
            if c is None or hw.shape != (len(c) - 1,) or not np.all(np.isfinite(hw)) or np.any(hw <= 0.0):
                raise ValueError(
                    "corridor_half_widths_m needs a corridor and one positive half-width per centreline "
                    f"segment, got shape {hw.shape} for {0 if c is None else len(c) - 1} segments"
                )

    def segment_half_widths(self) -> np.ndarray:
        """Half-width (m) of each corridor centreline segment, ``(M − 1,)``."""
        if self.corridor_centerline is None:
            raise ValueError("mission has no corridor")
        if self.corridor_half_widths_m is not None:
            return np.asarray(self.corridor_half_widths_m, dtype=float)
        return np.full(len(self.corridor_centerline) - 1, float(self.corridor_half_width_m))

    @property
    def goal(self) -> np.ndarray:
        return self.waypoints[-1]

    def leg_bearing(self, index: int) -> float:
        """Bearing (rad, ENU: 0 = east, counter-clockwise) of the leg ending at waypoint ``index``."""
        a = self.start if index == 0 else self.waypoints[index - 1]
        b = self.waypoints[index]
        return float(np.arctan2(b[1] - a[1], b[0] - a[0]))

    def _segment_distances(self, points: np.ndarray) -> np.ndarray:
        """Distance (m) from each point (…, 2) to each corridor centreline segment, (…, M − 1)."""
        if self.corridor_centerline is None:
            raise ValueError("mission has no corridor")
        p = np.asarray(points, dtype=float)[..., None, :]
        a = self.corridor_centerline[:-1]
        b = self.corridor_centerline[1:]
        ab = b - a
        t = np.clip(np.sum((p - a) * ab, axis=-1) / np.maximum(np.sum(ab * ab, axis=-1), 1e-18), 0.0, 1.0)
        closest = a + t[..., None] * ab
        return np.linalg.norm(p - closest, axis=-1)

    def distance_to_corridor(self, points: np.ndarray) -> np.ndarray:
        """Distance (m) from each point (…, 2) to the corridor centreline polyline."""
        return np.min(self._segment_distances(points), axis=-1)

    def in_safe(self, points: np.ndarray) -> np.ndarray:
        """True where a point lies in ``H_safe`` (always True for missions without a corridor): within
        the half-width of some centreline segment (:meth:`segment_half_widths`)."""
        pts = np.asarray(points, dtype=float)
        if self.corridor_centerline is None:
            return np.ones(pts.shape[:-1], dtype=bool)
        if self.corridor_half_widths_m is None:
            return self.distance_to_corridor(pts) <= self.corridor_half_width_m
        return np.any(self._segment_distances(pts) <= self.segment_half_widths(), axis=-1)


VALUE_TO_GO = ("centreline", "geodesic", "risk")
FRAMES = ("route", "leg")
MAX_WAYPOINTS = 10000  # the cap of a built-in track; the planner walks the waypoints still ahead per layout


def check_flyable(
    mission: Mission, radius_m: float, max_leg_m: float, max_waypoints: int = MAX_WAYPOINTS
) -> None:
    """Refuse a mission no vehicle could be scored on, naming the waypoint (1-based, as in a ground
    station) and why: raises :class:`~tvpomdp_hil.errors.ConfigError`.

    - a coordinate that is not finite;
    - more than ``max_waypoints`` waypoints;
    - a waypoint within ``radius_m`` of the one before it (or of the start, for the first): it would
      count as reached together with it, so it adds nothing but a chance to be scored out of order;
    - a leg longer than ``max_leg_m``, beyond which the planner's discounted value of the next
      waypoint is too small to steer by.
    """
    wps = np.asarray(mission.waypoints, dtype=float)
    start = np.asarray(mission.start, dtype=float)
    if wps.ndim != 2 or wps.shape[1] != 2 or wps.shape[0] == 0:
        raise ConfigError(f"waypoints must be a non-empty (N, 2) array, got shape {wps.shape}", source="mission")
    if not np.all(np.isfinite(start)):
        raise ConfigError(f"start is not finite: {start.tolist()}", source="mission")
    if wps.shape[0] > max_waypoints:
        raise ConfigError(f"{wps.shape[0]} waypoints, more than the {max_waypoints} supported", source="mission")
    prev = start
    for i, w in enumerate(wps):
        name = f"waypoint {i + 1}"
        if not np.all(np.isfinite(w)):
            raise ConfigError(f"coordinates are not finite: {w.tolist()}", source="mission", key=name)
        leg = float(np.hypot(*(w - prev)))
        before = "the start" if i == 0 else f"waypoint {i}"
        if leg <= radius_m:
            raise ConfigError(
                f"{leg:.2f} m from {before}, within the {radius_m:g} m reach radius: it would count as reached "
                "with it; remove it or move it further away",
                source="mission",
                key=name,
            )
        if leg > max_leg_m:
            raise ConfigError(
                f"{leg:.0f} m from {before}, longer than the {max_leg_m:.0f} m leg the planner can steer "
                "by; add waypoints in between",
                source="mission",
                key=name,
            )
        prev = w


def track_mission(
    count: int, spacing_m: float, amplitude_m: float, wavelength_m: float, skip_missed: bool = False
) -> Mission:
    """``count`` waypoints ``spacing_m`` apart in east along ``north = A sin(2π east / λ)``, then a goal."""
    east = spacing_m * np.arange(1, count + 2)
    north = amplitude_m * np.sin(2.0 * np.pi * east / wavelength_m)
    wps = np.column_stack([east, north])
    return Mission("track", wps, np.zeros(2), skip_missed=skip_missed)


def corridor_mission(length_m: float, width_m: float, bend_m: float, waypoint_spacing_m: float) -> Mission:
    """An S-bend corridor of ``length_m`` along east; guidance waypoints on its centreline end at the goal."""
    s = np.linspace(0.0, length_m, 201)
    north = bend_m * 0.5 * (1.0 - np.cos(2.0 * np.pi * s / length_m))
    center = np.column_stack([s, north])
    n_wp = max(1, int(round(length_m / waypoint_spacing_m)))
    ws = np.linspace(length_m / n_wp, length_m, n_wp)
    wps = np.column_stack([ws, bend_m * 0.5 * (1.0 - np.cos(2.0 * np.pi * ws / length_m))])
    return Mission("corridor", wps, np.zeros(2), center, width_m / 2.0)


def _guided_corridor(centre: np.ndarray, width_m: float, spacing_m: float, value_to_go: str) -> Mission:
    """A corridor mission around the polyline ``centre`` from its first point to its last (the goal).
    With the centreline value-to-go, guidance waypoints on the centreline at every vertex that turns
    it by more than 10 degrees (a corner, not a chord of an arc) and at most ``spacing_m`` apart along
    it in between; with the geodesic or the risk one, the
    goal alone (the paper's rover task scores only the goal, and the scorer's in-order rule would
    charge a route that cuts a bend for passing centreline waypoints it never needed)."""
    if value_to_go in ("geodesic", "risk"):
        return Mission("corridor", centre[-1:].copy(), centre[0].copy(), centre, width_m / 2.0, value_to_go)
    d = np.diff(centre, axis=0)
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    keep = np.concatenate([[0], 1 + np.flatnonzero(np.abs(np.diff(heading)) > np.radians(10.0)), [len(centre) - 1]])
    s = np.concatenate([[0.0], np.cumsum(np.hypot(d[:, 0], d[:, 1]))])  # arc length at each vertex
    wps = []
    for i, j in zip(keep[:-1], keep[1:], strict=True):
        n = max(1, int(np.ceil((s[j] - s[i]) / spacing_m - 1e-9)))
        at = s[i] + (s[j] - s[i]) * np.arange(1, n + 1) / n
        wps.append(np.column_stack([np.interp(at, s, centre[:, 0]), np.interp(at, s, centre[:, 1])]))
    return Mission("corridor", np.vstack(wps), centre[0].copy(), centre, width_m / 2.0, value_to_go)


def zigzag_corridor_mission(
    length_m: float, width_m: float, bend_m: float, legs: int, waypoint_spacing_m: float,
    value_to_go: str = "centreline",
) -> Mission:
    """A zig-zag corridor of ``legs`` straight legs along east, ``length_m`` in all, its corners
    alternately ``bend_m`` north of the start line and on it; waypoints as :func:`_guided_corridor`."""
    if legs < 1:
        raise ValueError(f"legs must be at least 1, got {legs}")
    x = np.linspace(0.0, length_m, legs + 1)
    y = np.where(np.arange(legs + 1) % 2 == 1, bend_m, 0.0)
    return _guided_corridor(np.column_stack([x, y]), width_m, waypoint_spacing_m, value_to_go)


def meander_corridor_mission(
    length_m: float, width_m: float, legs: int, waypoint_spacing_m: float = 10.0, value_to_go: str = "centreline"
) -> Mission:
    """A meander corridor along east: ``legs`` semicircles of radius ``length_m / (2 legs)`` (polylines
    of 5 degree chords), alternately north and south of the start line, ``length_m`` from start to
    goal. The shortest route through it runs along the inner edge of every bend, so each step's
    landing point is near an edge. Waypoints as :func:`_guided_corridor`."""
    if legs < 1:
        raise ValueError(f"legs must be at least 1, got {legs}")
    r = length_m / (2.0 * legs)
    phi = np.linspace(np.pi, 0.0, 37)
    arcs = []
    for k in range(legs):
        side = 1.0 if k % 2 == 0 else -1.0
        arc = np.column_stack([(2 * k + 1) * r + r * np.cos(phi), side * r * np.sin(phi)])
        arcs.append(arc if k == 0 else arc[1:])
    centre = np.vstack(arcs)
    centre[0], centre[-1] = (0.0, 0.0), (length_m, 0.0)
    return _guided_corridor(centre, width_m, waypoint_spacing_m, value_to_go)


def fork_corridor_mission(
    length_m: float, width_m: float, channel_width_m: float, bend_m: float, legs: int,
    value_to_go: str = "geodesic",
) -> Mission:
    """A chain of ``legs`` forks along east, start to goal ``length_m``, in ``legs + 1`` equal parts of
    ``ℓ``: a straight lead-in ``width_m`` wide (the track filter settles before the first channel), then
    per fork a straight channel ``channel_width_m`` wide on the start line beside a detour ``width_m``
    wide that leaves the fork's start square by ``bend_m``, north in the odd forks and south in the even
    ones (side by side, the detours of consecutive forks would join into a straight road beside the
    channels), runs parallel and comes back square to its end (``2·bend_m`` longer); past the goal a run-out of ``ℓ``, ``width_m`` wide, so a
    step that overshoots the goal ends in ``H_safe``. The channel is the short route; whether it is
    worth the risk of a slip carrying the vehicle out of it depends on ``T``. One centreline holds
    both branches of every fork (channel forward, detour back, the channel again: ``H_safe`` is the
    union of its segments' bands, so retracing a segment changes nothing), each segment with its
    branch's half-width. The goal is the only waypoint (as :func:`_guided_corridor` in geodesic mode);
    the centreline value-to-go would follow the retraced line, so only ``"geodesic"`` and ``"risk"`` are accepted."""
    if legs < 1:
        raise ValueError(f"legs must be at least 1, got {legs}")
    if value_to_go not in ("geodesic", "risk"):
        raise ValueError("a fork corridor needs value_to_go = 'geodesic' or 'risk' (its centreline retraces itself)")
    if not 0.0 < channel_width_m < width_m:
        raise ValueError(f"channel_width_m must be in (0, width_m = {width_m}), got {channel_width_m}")
    if not bend_m > 0.5 * (width_m + channel_width_m):
        raise ValueError(
            f"bend_m ({bend_m}) must exceed half the two widths ({0.5 * (width_m + channel_width_m)} m), "
            "or the detour would overlap its channel"
        )
    ell = length_m / (legs + 1)
    if not ell > width_m:
        raise ValueError(f"each of the {legs + 1} parts ({ell:.1f} m) must be longer than width_m ({width_m} m)")
    wide, narrow = 0.5 * width_m, 0.5 * channel_width_m
    pts: list[tuple[float, float]] = [(0.0, 0.0), (ell, 0.0)]
    hws: list[float] = [wide]
    for k in range(1, legs + 1):
        x0, x1 = k * ell, (k + 1) * ell
        y = bend_m if k % 2 == 1 else -bend_m  # alternate sides: two detours never join into a road
        for p, hw in (((x1, 0.0), narrow), ((x1, y), wide), ((x0, y), wide), ((x0, 0.0), wide),
                      ((x1, 0.0), narrow)):
            pts.append(p)
            hws.append(hw)
    pts.append((length_m + ell, 0.0))
    hws.append(wide)
    centre = np.array(pts)
    goal = np.array([[length_m, 0.0]])
    return Mission("corridor", goal, np.zeros(2), centre, wide, value_to_go, np.array(hws))


def mission_from_table(tbl: Table) -> Mission:
    kind = tbl.string("kind", choices=("track", "corridor"))
    if kind == "track":
        tbl.reject_unknown(["kind", "waypoints", "spacing_m", "amplitude_m", "wavelength_m", "skip_missed"])
        return track_mission(
            tbl.integer("waypoints", lo=1, hi=10000),
            tbl.number("spacing_m", lo=0.5, hi=10000.0),
            tbl.number("amplitude_m", 0.0, lo=0.0),
            tbl.number("wavelength_m", 1000.0, lo=1.0),
            tbl.boolean("skip_missed", False),
        )
    tbl.reject_unknown(
        ["kind", "length_m", "width_m", "bend_m", "waypoint_spacing_m", "shape", "legs", "value_to_go",
         "channel_width_m", "frame"]
    )
    frame = tbl.string("frame", "route", choices=FRAMES)
    m = _corridor_from_table(tbl)
    if frame == m.frame:
        return m
    return Mission(m.kind, m.waypoints, m.start, m.corridor_centerline, m.corridor_half_width_m, m.value_to_go,
                   m.corridor_half_widths_m, frame)


def _corridor_from_table(tbl: Table) -> Mission:
    """The corridor mission of a ``[mission]`` table whose keys were checked (:func:`mission_from_table`)."""
    shape = tbl.string("shape", "s-bend", choices=("s-bend", "zigzag", "meander", "forks"))
    value_to_go = tbl.string("value_to_go", "centreline", choices=VALUE_TO_GO)
    length, width = tbl.number("length_m", lo=1.0, hi=100000.0), tbl.number("width_m", lo=0.1)
    bend, spacing = tbl.number("bend_m", 0.0), tbl.number("waypoint_spacing_m", 10.0, lo=0.5)
    if tbl.has("channel_width_m") and shape != "forks":
        raise tbl.error("channel_width_m", f"is a field of the forks corridor; this corridor's shape is {shape}")
    if shape == "forks":
        if value_to_go not in ("geodesic", "risk"):
            raise tbl.error("value_to_go", "a forks corridor is planned on the geodesic or risk value-to-go only")
        try:
            return fork_corridor_mission(
                length, width, tbl.number("channel_width_m", lo=0.1), tbl.number("bend_m", lo=0.1),
                tbl.integer("legs", lo=1, hi=1000), value_to_go,
            )
        except ValueError as e:
            raise tbl.error("channel_width_m", str(e)) from None
    if shape == "meander":
        if tbl.has("bend_m"):
            raise tbl.error("bend_m", "does not apply to a meander: its bends are semicircles of radius length_m / (2 legs)")
        return meander_corridor_mission(length, width, tbl.integer("legs", lo=1, hi=1000), spacing, value_to_go)
    if shape == "zigzag":
        return zigzag_corridor_mission(length, width, bend, tbl.integer("legs", lo=1, hi=1000), spacing, value_to_go)
    if tbl.has("legs"):
        raise tbl.error("legs", "is a field of the zigzag and meander corridors; this corridor's shape is s-bend")
    m = corridor_mission(length, width, bend, spacing)
    wps = m.waypoints[-1:] if value_to_go in ("geodesic", "risk") else m.waypoints  # the goal alone, as _guided_corridor
    return Mission(m.kind, wps, m.start, m.corridor_centerline, m.corridor_half_width_m, value_to_go)


def random_track(
    rng: np.random.Generator,
    legs: int,
    leg_m: tuple[float, float],
    max_turn_rad: float = np.pi,
) -> Mission:
    """A track of ``legs`` straight legs from the origin, drawn from ``rng``: the first leg in any
    direction, each next one turned by a uniform angle in ``±max_turn_rad`` (π: out-and-back possible),
    lengths uniform in ``leg_m`` (m). For test suites and benches of mission geometry."""
    if legs < 1:
        raise ValueError(f"legs must be at least 1, got {legs}")
    lo, hi = float(leg_m[0]), float(leg_m[1])
    if not 0.0 < lo <= hi:
        raise ValueError(f"leg_m must be 0 < low <= high, got {leg_m}")
    bearing = rng.uniform(-np.pi, np.pi)
    pos = np.zeros(2)
    wps = []
    for k in range(legs):
        if k:
            bearing += rng.uniform(-max_turn_rad, max_turn_rad)
        pos = pos + rng.uniform(lo, hi) * np.array([np.cos(bearing), np.sin(bearing)])
        wps.append(pos)
    return Mission("track", np.array(wps), np.zeros(2))
