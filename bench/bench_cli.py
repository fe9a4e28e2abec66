"""How fast the CLI answers: ``tvpomdp-hil --help`` and every ``VERB --help`` against ``import numpy``.

Each command is a fresh process, run ``--runs`` times interleaved (so a load spike hits every
command alike); prints min and median wall time and their ratio to ``python -c "import numpy"``,
the floor any numpy program pays. Run: ``.venv/bin/python bench/bench_cli.py [--runs 7] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

CLI = str(Path(sys.executable).parent / "tvpomdp-hil")
VERBS = ("demo", "run", "replay", "estimate", "experiment", "sitl", "proxy")


def commands() -> dict[str, list[str]]:
    cmds = {"python -c 'import numpy'": [sys.executable, "-c", "import numpy"], "tvpomdp-hil --help": [CLI, "--help"]}
    cmds.update({f"tvpomdp-hil {v} --help": [CLI, v, "--help"] for v in VERBS})
    return cmds


def wall_s(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True, timeout=120)
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=7, help="runs of each command (default 7)")
    ap.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = ap.parse_args()
    cmds = commands()
    times: dict[str, list[float]] = {name: [] for name in cmds}
    for _ in range(args.runs):
        for name, cmd in cmds.items():
            times[name].append(wall_s(cmd))
    base = "python -c 'import numpy'"
    base_min, base_med = min(times[base]), statistics.median(times[base])
    rows = {name: {"min_s": min(ts), "median_s": statistics.median(ts), "ratio_min": min(ts) / base_min,
                   "ratio_median": statistics.median(ts) / base_med} for name, ts in times.items()}
    if args.json:
        print(json.dumps({"runs": args.runs, "commands": rows}))
        return 0
    w = max(len(n) for n in rows)
    print(f"{'command'.ljust(w)}  {'min s':>7}  {'median s':>8}  {'x numpy (min)':>13}  {'x numpy (median)':>16}")
    for name, r in rows.items():
        print(f"{name.ljust(w)}  {r['min_s']:7.3f}  {r['median_s']:8.3f}  {r['ratio_min']:13.2f}  {r['ratio_median']:16.2f}")
    print(f"{args.runs} runs each, interleaved; wall time of a fresh process")
    return 0


if __name__ == "__main__":
    sys.exit(main())
