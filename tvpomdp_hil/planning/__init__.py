"""Planners: one interface (:class:`Planner`), one problem (:class:`GridTVPOMDP`), several solvers.

The controller calls, once per mission, ``planner.reset(mission, profile)`` and, once per decision
step, ``planner.decide(belief, t_s, T_hat, progress, rng) -> Decision`` with the current belief
(:class:`~tvpomdp_hil.belief.GridBelief`), the estimate ``T̂_t`` and the mission progress
(:class:`~tvpomdp_hil.progress.MissionProgress`, advanced by
:class:`~tvpomdp_hil.progress.MissionScorer`). The decision's ``course_rad``/``speed_mps`` are the
setpoint; ``reference_bearing_rad`` is what to pass back to ``belief.predict`` with its action.

``reset`` casts the mission as a :class:`~tvpomdp_hil.planning.problem.GridTVPOMDP` (kernels,
layout per leg, rewards, actions: the model below); ``decide`` hands it, the belief and a ``T``
sequence to the planner's solver: QMDP over time-varying value iteration
(:mod:`~tvpomdp_hil.planning.mpse`, also the ``oracle`` and ``nominal`` rows), or DT-POMDP,
TA-PBVI, TA-DESPOT (:mod:`~tvpomdp_hil.planning.baselines`). No solver reads another's state.

How the MPSE planner models the mission
---------------------------------------
*Frame and grid.* Each decision plans on a square grid (side ``[planner].extent_m``, cells of
``cell_m``) in the frame of the current leg: ``u`` along the bearing of the leg to
``progress.next_index``, ``v`` to its left, the vehicle's belief mean ``along_fraction`` of the way
up the window. The actions' course offsets are relative to that bearing, so in this frame every
action is the same fixed move for every leg: the kernels ``N_a``, ``D_a`` are built once per
mission, as sparse operators from the translation-invariant stencils of :mod:`tvpomdp_hil.model`
on the window padded by the largest move. Over the horizon the frame is held (the actions stay
relative to today's leg; a bending track is followed with course offsets, which span ±90°).

*Progress and "in order".* Only waypoints from ``next_index`` on exist for the planner (those
behind were reached or missed, as :class:`~tvpomdp_hil.progress.MissionScorer` decides: a passed
waypoint is missed and the next one becomes the target). The window's *near* waypoints are the run
from ``next_index`` whose stations (their ``u``) rise and lie within a step of the window's far
edge. A near waypoint pays ``reward.waypoint`` (the goal ``reward.goal``) on the step that *crosses
its station* forward and whose straight segment passes close to it (nominal segment, and a
quadrature of the deviated ones: :func:`~tvpomdp_hil.model.waypoint_crossing_rewards`; with
``model_turns``, the default, each move's segment is first shifted by where the vehicle's heading
loop really puts it after turning from the leg's bearing, so a sharp pass at speed misses as the
vehicle would): in full
within the aim radius (half the scored radius, at least a cell), in equal steps less out to the
scored radius (``aim_levels`` radii in all), so plans pass near the centre with room for the
position error the scorer on truth sees, and values stay smooth over start cells. "Crossing" is judged on the grid rows the move's mass
lands in, so it telescopes exactly with the kernels: course offsets within ±90° make the row
non-decreasing, hence a waypoint is paid at most once along any path, the state needs no memory of
progress inside the horizon, and loitering near a waypoint earns nothing. A missed waypoint does not
block the next (the scorer's rule). Rows at or past the goal's station, when the goal ends the near
run, are absorbing with value 0. When the run ends at a turn the held frame cannot follow (the next
station rises by no more than the scored radius, as at a square's corner or an out-and-back, or the
next leg's bearing in
the frame is beyond the actions' course span: ±90° for the USV, ±30° for the rover), the rows past
its last station are absorbing too, valued by the terminal value below: the frame cannot follow it, and backing those
rows up would make every plan that reaches the turn look worse than dawdling before it. A waypoint
that is beyond the window is valued by the terminal value alone, whatever the leg's length. Once
the vehicle is past the target's station without having reached it (the goal, which cannot be
skipped, or any waypoint within the scorer's radius band before it counts as missed) the reference
bearing turns to point at the target (:func:`reference_bearing`), so the action set can reach it.
For the rover on a plain track mission (its reward pays only the goal) each waypoint is worth the
goal's value to the planner, so reaching it outweighs cutting its corner; the scorer still scores
the paper's rewards.

*Step rewards.* ``reward.safe_step`` / ``reward.unsafe_step`` for the cell a step ends in (inside
or outside ``H_safe``; both 0 for the USV).

*Terminal value* at the horizon, for cells of the padding (mass leaving the window) and for the
absorbing rows: a value-to-go, with ``L`` the longest step, ``G(n) = (1−γⁿ)/(1−γ)``, ``w₀`` the
first waypoint still ahead of the cell (the first near one whose station is beyond the cell's row,
else the first waypoint after the near run) and ``d`` the straight distance from the cell to it:
``safe_step·G(n) + (unsafe_step − safe_step)·G(outside/L_lat) + γ^(d/L)·C(w₀)
− (waypoint/spacing)·cross_track``, where ``C(w₀) = Σ_{k≥w₀} value_k γ^((s_k − s_w₀)/L)`` is what the
waypoints from ``w₀`` on are worth followed along the path (``s`` its length to each), ``n`` is
``(d + s_goal − s_w₀)/L``, ``cross_track`` the distance to the path from the current leg through
the leg into the first waypoint after the near run (so a later part of the mission that comes back
near the window is not mistaken for progress), ``outside`` the distance beyond ``H_safe`` and
``L_lat`` the largest sideways component of a step. For a corridor mission whose reward pays only
the goal, ``d`` and ``s`` are replaced by the path length left from the cell's nearest point of the
path (its waypoints are guidance on the centreline). Padding cells are not backed up (absorbing),
so a move that leaves the window is valued by this value-to-go. Cross-track and corridor distances
are evaluated on every other cell and interpolated. With the option ``time_limit_s`` (off by
default) ``C(w₀)`` counts only the waypoints the vehicle could still reach at full speed after the
horizon before that mission time, plus ``TIE_BREAK`` (10⁻³) of the uncut value so that progress breaks
the tie when nothing is in reach (:meth:`~tvpomdp_hil.planning.problem.GridTVPOMDP.reach_m`; a
goal-only reward is left uncut).

*Time-varying model.* Step ``k`` of the horizon uses ``T_k = clip(T̂ + k·ṡ, 0, 1)``, with ``ṡ``
the change of ``T̂`` since the previous decision per decision step, clipped to ``±Δmax`` (``Δmax``
from the profile) — the rate-bounded extrapolation; ``extrapolate=False`` holds ``T̂``. ``T`` enters
every backup as the scalar mixing weight only: ``Q_k = T_k (R^N + N W) + (1−T_k)(R^D + D W)``.

*Belief space.* QMDP over the time-varying model: ``V_k`` (k ≥ 1) are state values by backward
induction over the horizon; the root takes ``argmax_a Σ_s b(s) Q_0(s, a)`` over the belief's
support (cells holding ``support_mass`` of it, at most ``max_support``). QMDP assumes the state
is known after one step — reasonable here, where a step's fixes pin the position to a cell. Its
known bias shows next to a small target with a wide belief: it may value a stopped step (after
which it assumes the position known) above a move that hits the target with the belief's
probability; a stopped step does sharpen the belief, so the next decision moves.

*Cost.* The root uses every action (152 for the USV) and a 5-bin deviation quadrature (plus the two
clip masses) for its kernels and rewards; the backups below it use every course at
``deep_speeds`` speed levels one step down and ``deeper_speeds`` further down (default 1 and 1:
the 19 full-speed courses for the USV; on usv-s2 over 8 seeds 2 speed levels one step down gave
the same waypoint count, 136.4 vs 136.5, at 1.5× the cost), with a 1-bin quadrature (the clip
masses and the interior mean). Kernels and rewards of a level always share their quadrature,
which the no-double-credit argument above needs. A level's kernels are mixtures of a few shared
straight moves (a course's nominal move is its neighbour's deviation node when the clip is a
multiple of the course step), applied to the value grid once each: 21 moves for the 19 USV
courses instead of 19 × 4 (nominal and three nodes each). This is what keeps a USV decision within
its latency budget.
Layouts are cached: a second decision on the same grid placement and
progress (e.g. re-planning when ``T̂`` moves) reuses rewards and geometry and only redoes the
backups. Deterministic: same inputs and history → same decision.
"""

from __future__ import annotations

from ..progress import MissionProgress
from .base import Decision, Planner, reference_bearing
from .baselines import BASELINES, make_baseline
from .baselines import ESTIMATOR_FOR as _BASELINE_ESTIMATORS
from .mpse import MPSEPlanner
from .problem import GridTVPOMDP, ProblemOptions, T_schedule

__all__ = [
    "BASELINES",
    "ESTIMATOR_FOR",
    "PLANNERS",
    "REFERENCE_PLANNERS",
    "Decision",
    "GridTVPOMDP",
    "MPSEPlanner",
    "MissionProgress",
    "Planner",
    "ProblemOptions",
    "T_schedule",
    "make_planner",
    "reference_bearing",
]


REFERENCE_PLANNERS: dict[str, str] = {"oracle": "oracle", "nominal": "nominal"}
"""Reference rows: the MPSE planner fed the simulator's true ``T_t``, or ``T̂`` fixed at the prior
(planner name → estimator, :mod:`tvpomdp_hil.estimation.reference`)."""

ESTIMATOR_FOR = {**_BASELINE_ESTIMATORS, **REFERENCE_PLANNERS}

PLANNERS = ("mpse", *BASELINES, *REFERENCE_PLANNERS)


def make_planner(name: str, **options: object) -> Planner:
    """A planner by name (``"mpse"``, ``"dt-pomdp"``, ``"ta-pbvi"``, ``"ta-despot"``); options go to its
    constructor. :data:`ESTIMATOR_FOR` names the estimator each is paired with in the paper."""
    if name == "mpse" or name in REFERENCE_PLANNERS:
        return MPSEPlanner(**options)  # type: ignore[arg-type]
    if name in BASELINES:
        return make_baseline(name, **options)
    raise ValueError(f"unknown planner {name!r} (known: {', '.join(PLANNERS)})")
