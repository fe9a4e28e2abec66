"""Results files (CSV, JSON: one row per run) and the Markdown tables in the paper's layout.

A cell is the mean over the seeds that completed, ± the half-width of the 95 % t-interval
(``t_{0.975, n−1} · s / √n``; "± n/a" for a single seed), with the paper's value in parentheses.
Failed runs are excluded from the cells and listed below the tables; a cell with fewer runs than
seeds says ``n=k``. When the reference rows ran, per scenario the task-metric difference
``oracle − nominal`` and each planner − ``autopilot-auto`` follow, with the 95 % interval paired by
seed (Welch's when the rows share fewer than two seeds) and the ratio of the gap to its half-width.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from .spec import AUTO_PLANNER, PAPER, PLANNER_LABELS, PLANNERS, TABLES, TASK_METRIC

SUMMARY_COLUMNS = (
    "mae", "waypoints_reached", "waypoints_total", "goal_reached", "goal_distance_m", "cost", "reward", "unsafe_steps",
    "scored_on", "decisions", "decision_latency_ms_p50", "decision_latency_ms_p99", "fixes", "fixes_rejected", "duration_s",
    "truncated",
)
COLUMNS = (
    "run_id", "table", "scenario", "vehicle", "planner", "estimator", "seed", "status", "end_reason", "error",
    *SUMMARY_COLUMNS, "replay_matches", "attempts", "duration_limit_s", "wall_limit_s", "wall_s", "log", "planner_options",
    "scenario_source",
)
"""The results columns, in order (CSV header; every JSON row has exactly these keys)."""

METRIC_COLUMNS = tuple(c for c in SUMMARY_COLUMNS if not c.startswith("decision_latency")) + ("end_reason", "status")
"""The columns a lockstep run reproduces exactly (everything but wall-clock figures)."""

TABLE_TITLES = {
    "usv": "Table I — USV (simulated marine): MAE of T̂_t / waypoints followed",
    "rover": "Table II — rover: MAE of T̂_t / cost incurred",
}


def order_key(row: dict[str, Any], scenario_order: list[str], planner_order: list[str]) -> tuple[Any, ...]:
    sc = row["scenario"]
    pl = row["planner"]
    return (scenario_order.index(sc) if sc in scenario_order else len(scenario_order), sc,
            planner_order.index(pl) if pl in planner_order else len(planner_order), pl, row["seed"])


def clean_row(row: dict[str, Any]) -> dict[str, Any]:
    """Exactly :data:`COLUMNS`, in order (missing ones ``None``)."""
    return {c: row.get(c) for c in COLUMNS}


def write_results(rows: list[dict[str, Any]], out_dir: Path, meta: dict[str, Any]) -> tuple[Path, Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    clean = [clean_row(r) for r in rows]
    csv_path = out_dir / "results.csv"
    with csv_path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=list(COLUMNS))
        w.writeheader()
        for r in clean:
            w.writerow({k: "" if v is None else v for k, v in r.items()})
    json_path = out_dir / "results.json"
    json_path.write_text(json.dumps({"experiment": meta, "columns": list(COLUMNS), "runs": clean}, indent=1,
                                    default=str) + "\n", encoding="utf-8")
    return csv_path, json_path


# ------------------------------------------------------------------ statistics


def mean_ci(values: Iterable[float | None], confidence: float = 0.95) -> tuple[float, float | None, int]:
    """Mean, 95 % t-interval half-width (``None`` for n < 2) and n, over the finite values."""
    v = np.array([float(x) for x in values if x is not None and math.isfinite(float(x))], dtype=float)
    n = int(v.size)
    if n == 0:
        return math.nan, None, 0
    if n == 1:
        return float(v[0]), None, 1
    half = float(stats.t.ppf(0.5 + confidence / 2.0, n - 1) * v.std(ddof=1) / math.sqrt(n))
    return float(v.mean()), half, n


def paired_difference(a: dict[int, float], b: dict[int, float], confidence: float = 0.95
                      ) -> tuple[float, float | None, int, str]:
    """Mean of ``a − b`` with its CI half-width, the number of runs it rests on and the method.

    ``a``, ``b`` map seed → metric. With at least two seeds in common the difference is paired by
    seed (every planner meets the same disturbance draws for a seed: common random numbers) and the
    interval is the t-interval of the per-seed differences; otherwise it is Welch's interval for
    two independent samples. ``None`` half-width when neither can be formed.
    """
    fa = {k: float(v) for k, v in a.items() if v is not None and math.isfinite(float(v))}
    fb = {k: float(v) for k, v in b.items() if v is not None and math.isfinite(float(v))}
    common = sorted(set(fa) & set(fb))
    if len(common) >= 2:
        mean, half, n = mean_ci([fa[k] - fb[k] for k in common], confidence)
        return mean, half, n, "paired"
    va, vb = np.array(list(fa.values())), np.array(list(fb.values()))
    if va.size == 0 or vb.size == 0:
        return math.nan, None, 0, "none"
    mean = float(va.mean() - vb.mean())
    if va.size < 2 or vb.size < 2:
        return mean, None, int(min(va.size, vb.size)), "welch"
    qa, qb = va.var(ddof=1) / va.size, vb.var(ddof=1) / vb.size
    se = math.sqrt(qa + qb)
    if se == 0.0:
        return mean, 0.0, int(min(va.size, vb.size)), "welch"
    df = (qa + qb) ** 2 / (qa**2 / (va.size - 1) + qb**2 / (vb.size - 1))
    return mean, float(stats.t.ppf(0.5 + confidence / 2.0, df) * se), int(min(va.size, vb.size)), "welch"


def _by_seed(rows: list[dict[str, Any]], scenario: str, planner: str, key: str) -> dict[int, float]:
    return {int(r["seed"]): r.get(key) for r in _ok(rows, scenario, planner)}


def gap_table(rows: list[dict[str, Any]], scenarios: list[dict[str, Any]], a: str, b: str) -> list[str]:
    """Per scenario: the task metric of ``a`` and ``b`` and their difference ``a − b`` with its 95 % CI."""
    la, lb = PLANNER_LABELS.get(a, a), PLANNER_LABELS.get(b, b)
    lines = [f"| Scenario | task metric | {la} | {lb} | {a} − {b} (95 % CI) | runs | CI | gap / half-width |",
             "|---|---|---|---|---|---|---|---|"]
    for sc in scenarios:
        metric, metric_name = TASK_METRIC[sc["kind"]]
        ra, rb = _by_seed(rows, sc["name"], a, metric), _by_seed(rows, sc["name"], b, metric)
        if not ra and not rb:
            continue
        ma, ha, _ = mean_ci(ra.values())
        mb, hb, _ = mean_ci(rb.values())
        mean, half, n, method = paired_difference(ra, rb)

        def cell(m: float, h: float | None) -> str:
            return "—" if math.isnan(m) else f"{m:.1f} ± " + ("n/a" if h is None else f"{h:.1f}")

        ratio = f"{abs(mean) / half:.2f}" if half and not math.isnan(mean) else "n/a"
        lines.append(f"| {sc['name']} | {metric_name} | {cell(ma, ha)} | {cell(mb, hb)} | {cell(mean, half)} | {n} | "
                     f"{method} | {ratio} |")
    return lines


GAP_NOTE = ("Differences are paired by seed when both rows ran the same seeds: seed k gives every planner "
            "the same disturbance draws (the SITL draws period j's course deviation from its own stream "
            "SeedSequence([k, 'dist', j]), periods counted from arming), so the per-seed difference removes "
            "the draws' effect; otherwise Welch's interval. The GPS noise stream is seeded too, but which "
            "noise falls on which mission second depends on when the vehicle armed.")


def reference_sections(rows: list[dict[str, Any]], meta: dict[str, Any]) -> list[str]:
    """``oracle − nominal`` per scenario (what a perfect ``T̂_t`` buys the MPSE planner), and every other
    planner against the autopilot's AUTO mode, when those rows ran."""
    planners = list(meta["planners"])
    scenarios = list(meta["scenarios"])
    out: list[str] = []
    if "oracle" in planners and "nominal" in planners:
        out += ["## What knowing T_t is worth: oracle − nominal", "",
                "The MPSE planner fed the SITL's true T_t (oracle) against the same planner with T̂ fixed at "
                "the prior (nominal); task metric: waypoints followed (USV), cost incurred (rover; higher is "
                "better). " + GAP_NOTE, ""]
        out += gap_table(rows, scenarios, "oracle", "nominal") + [""]
    if AUTO_PLANNER in planners:
        others = [p for p in planners if p != AUTO_PLANNER]
        out += ["## Against the autopilot's own AUTO mode", "",
                "The scenario's mission uploaded and flown in AUTO (WP_RADIUS, WP_SPEED, path following) "
                "under the same disturbances; a positive difference means the planner did better than AUTO. "
                + GAP_NOTE, ""]
        for p in others:
            out += [f"### {PLANNER_LABELS.get(p, p)} − AUTO", ""]
            out += gap_table(rows, scenarios, p, AUTO_PLANNER) + [""]
    return out


def format_cell(values: list[Any], digits: int, seeds: int, paper: float | None, paper_digits: int) -> str:
    """``mean ± half (paper)``; ``[n=k]`` when fewer than ``seeds`` runs count; ``—`` when none does."""
    mean, half, n = mean_ci(values)
    paper_s = f" ({paper:.{paper_digits}f})" if paper is not None else ""
    if n == 0:
        return "—" + paper_s
    body = f"{mean:.{digits}f} ± " + (f"{half:.{digits}f}" if half is not None else "n/a")
    if n < seeds:
        body += f" [n={n}]"
    return body + paper_s


def _ok(rows: list[dict[str, Any]], scenario: str, planner: str) -> list[dict[str, Any]]:
    return [r for r in rows if r["scenario"] == scenario and r["planner"] == planner and r["status"] == "ok"]


def section_table(rows: list[dict[str, Any]], scenarios: list[tuple[str, str]], planners: list[str], kind: str,
                  seeds: int, with_paper: bool) -> list[str]:
    """One Markdown table: a row per planner, MAE and task metric per scenario (``(name, header)`` pairs)."""
    metric, metric_name = TASK_METRIC[kind]
    head = ["Algorithm"]
    for _, label in scenarios:
        head += [f"{label} MAE", f"{label} {metric_name}"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for p in planners:
        cells = [PLANNER_LABELS.get(p, p)]
        for sc, _ in scenarios:
            ok = _ok(rows, sc, p)
            paper = PAPER.get((sc, p)) if with_paper else None
            cells.append(format_cell([r["mae"] for r in ok], 3, seeds, paper[0] if paper else None, 3))
            cells.append(format_cell([r[metric] for r in ok], 1, seeds, paper[1] if paper else None, 0))
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def latency_table(rows: list[dict[str, Any]], planners: list[str], scenarios: list[str]) -> list[str]:
    lines = ["| Scenario | Algorithm | decisions | latency p50 (ms) | latency p99 (ms) | wall per run (s) | runs ok |",
             "|---|---|---|---|---|---|---|"]
    for sc in scenarios:
        for p in planners:
            all_runs = [r for r in rows if r["scenario"] == sc and r["planner"] == p]
            if not all_runs:
                continue
            ok = [r for r in all_runs if r["status"] == "ok"]

            def m(key: str, rs: list[dict[str, Any]] = ok) -> str:
                mean, _, n = mean_ci(r.get(key) for r in rs)
                return f"{mean:.1f}" if n else "—"

            lines.append(f"| {sc} | {PLANNER_LABELS.get(p, p)} | {m('decisions')} | {m('decision_latency_ms_p50')} | "
                         f"{m('decision_latency_ms_p99')} | {m('wall_s', all_runs)} | {len(ok)}/{len(all_runs)} |")
    return lines


def speed_lines(rows: list[dict[str, Any]], meta: dict[str, Any]) -> list[str]:
    """The sweep's closed-loop speed (simulated mission seconds per wall second, per run and for the whole
    sweep) and how many logs replayed to their logged summary (checked when the plots are drawn)."""
    ok = [r for r in rows if r.get("status") == "ok" and r.get("duration_s") and r.get("wall_s")]
    if not ok:
        return []
    sim_s = sum(float(r["duration_s"]) for r in ok)
    run_wall_s = sum(float(r["wall_s"]) for r in ok)
    line = (f"Closed loop: {sim_s:.0f} simulated s in {run_wall_s:.0f} s of run wall time, "
            f"{sim_s / run_wall_s:.0f}× real time per run")
    if meta.get("wall_s"):
        line += f"; the whole sweep {sim_s / float(meta['wall_s']):.0f}× real time"
    checked = [r for r in rows if r.get("replay_matches") is not None]
    if checked:
        good = sum(1 for r in checked if r["replay_matches"] is True)
        line += f"; {good}/{len(checked)} logs replay to their logged summary"
    else:
        line += "; replay not checked (--no-plots)"
    return [line + ".", ""]


def markdown_report(rows: list[dict[str, Any]], meta: dict[str, Any]) -> str:
    """The whole report: Tables I and II (those that ran), user sections, latency, failures."""
    planners_run: list[str] = list(meta["planners"])
    seeds = len(meta["seeds"])
    scenarios_run = [s["name"] for s in meta["scenarios"]]
    out = ["# tvpomdp-hil experiment", "",
           f"{len(rows)} runs: scenarios {', '.join(scenarios_run)}; planners {', '.join(planners_run)}; "
           f"seeds {meta['seeds'][0]}..{meta['seeds'][-1]} ({seeds}); "
           f"{'mission time limit ' + format(meta['duration_s'], 'g') + ' s' if meta.get('duration_s') else 'full-length missions'}; "
           f"lockstep SITL over MAVLink.", "",
           "Cells: mean ± 95 % CI half-width (t-interval over seeds); the paper's value in parentheses.", ""]
    code = meta.get("code") or {}
    if code.get("commit"):
        out += [f"Code: {code['commit'][:12]}{' with local changes' if code.get('dirty') else ''}; "
                f"{meta.get('scheduler', '')}; {meta.get('wall_s', 0.0):.0f} s wall.", ""]
    out += speed_lines(rows, meta)
    if meta.get("interrupted"):
        out += [f"**Interrupted**: {len(rows)} of {meta.get('planned_runs')} runs completed.", ""]
    timed = sorted(p for p, o in (meta.get("planner_options") or {}).items() if o.get("time_budget_s") is not None)
    if timed:
        out += [f"Note: {', '.join(timed)} ran on a wall-time budget (time_budget_s): their figures depend on "
                "the machine and its load, unlike the rest of the table.", ""]
    if meta.get("skipped"):
        out += ["Skipped (not available in this build): "
                + "; ".join(f"{k} ({v})" for k, v in meta["skipped"].items()), ""]
    table_planners = list(PLANNERS) + [p for p in planners_run if p not in PLANNERS]
    for table, names in TABLES.items():
        present = [n for n in names if n in scenarios_run]
        if not present:
            continue
        cols = [(n, "S" + n.rsplit("-s", 1)[-1]) for n in present]
        out += [f"## {TABLE_TITLES[table]}", ""]
        out += section_table(rows, cols, table_planners, table, seeds, with_paper=True)
        out += [""]
    for s in meta["scenarios"]:
        if s["table"] != "user":
            continue
        out += [f"## {s['name']} (user scenario, {s['source']}): MAE of T̂_t / {TASK_METRIC[s['kind']][1]}", ""]
        out += section_table(rows, [(s["name"], s["name"])], planners_run, s["kind"], seeds, with_paper=False)
        out += [""]
    out += reference_sections(rows, meta)
    out += ["## Decision latency and wall time per run", ""]
    out += latency_table(rows, planners_run, scenarios_run)
    out += [""]
    failed = [r for r in rows if r["status"] != "ok"]
    if failed:
        out += [f"## Failed runs ({len(failed)})", ""]
        out += [f"- `{r['run_id']}`: {r['error']}" for r in failed]
        out += [""]
    return "\n".join(out)
