"""Fly seeded random missions (and the real-ArduPilot plan shapes) through the SITL; print flown/total.

Each mission is written as a QGC .plan, flown by ``tvpomdp-hil run --mission`` against the bundled
SITL in lockstep on a scenario with ``T`` constant, and scored on the SITL's ground truth: a mission
is *flown* when every waypoint and the goal were reached. Also prints the decision latency p50/p99
of each run (wall time of the controller's decisions: inflated on a loaded machine).

    .venv/bin/python bench/bench_missions.py --vehicle usv --missions 6 --legs 4 --leg-m 5 500 --seed 1
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sitl.testing import SitlProcess  # noqa: E402
from tvpomdp_hil.geodesy import GeoOrigin  # noqa: E402
from tvpomdp_hil.missionfiles import write_plan  # noqa: E402
from tvpomdp_hil.missions import Mission, random_track  # noqa: E402

CLI = str(Path(sys.executable).parent / "tvpomdp-hil")
HOME = {"usv": (-35.363261, 149.165230, "usv-s1", 2.5), "turtlebot": (40.11, -88.227, "rover-s1", 0.22)}
SHAPES = {
    "square20_north": [(0, 20), (20, 20), (20, 0), (0, 0)],
    "square40_nes_home": [(0, 40), (40, 40), (40, 0), (0, 0)],
    "east150": [(150, 0)],
    "out_and_back60": [(60, 0), (0, 0)],
}


def fly(vehicle: str, mission: Mission, workdir: Path, name: str) -> dict:
    lat, lon, scenario, speed = HOME[vehicle]
    path = workdir / f"{name}.plan"
    write_plan(path, mission, GeoOrigin(lat, lon, 0.0))
    pts = np.vstack([mission.start, mission.waypoints])
    length = float(np.sum(np.hypot(*np.diff(pts, axis=0).T)))
    limit = math.ceil(2.0 * length / speed + 60.0 * len(mission.waypoints) + 60.0)
    with SitlProcess(["--vehicle", vehicle, "--scenario", scenario, "--lockstep"]) as sitl:
        out = subprocess.run(
            [CLI, "run", "--connect", sitl.tcp_url, "--vehicle", vehicle, "--scenario", scenario, "--mission",
             str(path), "--lockstep", "--yes", "--json", "--duration", str(limit), "--log", str(path.with_suffix(".mcap"))],
            capture_output=True, text=True, cwd=ROOT, timeout=3600,
        )
    if out.returncode != 0:
        return {"error": out.stderr.strip().splitlines()[-1] if out.stderr.strip() else f"exit {out.returncode}"}
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicle", default="usv", choices=sorted(HOME))
    ap.add_argument("--missions", type=int, default=4, help="random missions to fly")
    ap.add_argument("--legs", type=int, default=4)
    ap.add_argument("--leg-m", type=float, nargs=2, default=(5.0, 500.0), metavar=("LO", "HI"))
    ap.add_argument("--max-turn-deg", type=float, default=180.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--shapes", action="store_true", help="also fly the real-ArduPilot plan shapes")
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    runs = [(f"random{k}", random_track(rng, a.legs, tuple(a.leg_m), math.radians(a.max_turn_deg)))
            for k in range(a.missions)]
    if a.shapes:
        runs += [(n, Mission("track", np.array(w, float), np.zeros(2))) for n, w in SHAPES.items()]
    flown = 0
    with tempfile.TemporaryDirectory() as tmp:
        for name, m in runs:
            s = fly(a.vehicle, m, Path(tmp), name)
            n = len(m.waypoints)
            ok = "error" not in s and s["waypoints_reached"] == n - 1 and s["goal_reached"]
            flown += ok
            legs = np.hypot(*np.diff(np.vstack([m.start, m.waypoints]), axis=0).T)
            print(f"{name:18s} legs {np.round(legs).astype(int).tolist()} "
                  + (f"error: {s['error']}" if "error" in s else
                     f"waypoints {s['waypoints_reached']}/{n - 1} goal {s['goal_reached']} "
                     f"({s['goal_distance_m']:.1f} m) t {s['duration_s']:.0f} s "
                     f"decision p50/p99 {s['decision_latency_ms_p50']:.0f}/{s['decision_latency_ms_p99']:.0f} ms"),
                  flush=True)
    print(f"flown {flown}/{len(runs)} ({a.vehicle}, seed {a.seed})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
