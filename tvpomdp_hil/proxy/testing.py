"""Run the proxy in its own process for tests and fault-injection harnesses.

>>> with ProxyProcess("udpout:127.0.0.1:14551", ["--loss", "0.3"]) as px:   # doctest: +SKIP
...     link = connect(f"udpout:127.0.0.1:{px.port}")   # talk to the autopilot through it
...     ...
...     stats = px.stop()          # SIGTERM, clean exit, final counters (JSON dict)
...     stats["down"]["unique_intact_out_by_msgid"]["24"]   # GPS_RAW_INT frames it let through

The proxy binds an ephemeral port unless ``listen`` says otherwise; its process is killed on exit,
whatever happens. ``stats()`` reads the JSON it rewrites every second while running.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import tempfile
import threading
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

ROOT = Path(__file__).resolve().parent.parent.parent


class ProxyProcess:
    """``python -m tvpomdp_hil.proxy --listen LISTEN --forward FORWARD ARGS...`` as a context manager."""

    def __init__(self, forward: str, args: Sequence[str] = (), *, listen: str = "udpin:127.0.0.1:0",
                 stats_json: str | Path | None = None, max_duration_s: float = 600.0,
                 startup_timeout_s: float = 20.0, python: str | None = None) -> None:
        self._tmp: tempfile.TemporaryDirectory[str] | None = None
        if stats_json is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="proxy-")
            stats_json = Path(self._tmp.name) / "stats.json"
        self.stats_path = Path(stats_json)
        self.cmd = [python or sys.executable, "-m", "tvpomdp_hil.proxy", "--listen", listen, "--forward", forward,
                    "--duration", str(max_duration_s), "--stats-json", str(self.stats_path), *args]
        self.startup_timeout_s = startup_timeout_s
        self.proc: subprocess.Popen[str] | None = None
        self.lines: list[str] = []
        self.listen = ""
        self.forward = ""
        self.returncode: int | None = None

    @property
    def port(self) -> int:
        """The bound listen port (for ``udpin:...:0``)."""
        return int(self.listen.rsplit(":", 1)[1])

    def __enter__(self) -> ProxyProcess:
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        self.proc = subprocess.Popen(self.cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     cwd=str(ROOT), env=env)
        ready: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._reader, args=(ready,), daemon=True).start()
        try:
            ready.get(timeout=self.startup_timeout_s)
        except queue.Empty:
            self.__exit__(None, None, None)
            raise RuntimeError("proxy did not start:\n" + "\n".join(self.lines)) from None
        for line in self.lines:
            if line.startswith("proxy: listen "):
                self.listen = line.split(" ", 2)[2]
            elif line.startswith("proxy: forward "):
                self.forward = line.split(" ", 2)[2]
        if not self.listen:
            self.__exit__(None, None, None)
            raise RuntimeError("proxy failed:\n" + "\n".join(self.lines))
        return self

    def _reader(self, ready: queue.Queue[str]) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))
            if line.startswith(("proxy: ready", "tvpomdp-hil proxy: error")):
                ready.put(line)
        ready.put("")

    def stats(self) -> dict[str, Any]:
        """The counters as last written (every second while running, and at exit)."""
        return json.loads(self.stats_path.read_text(encoding="utf-8"))

    def stop(self, timeout_s: float = 10.0) -> dict[str, Any]:
        """SIGTERM, wait for the clean exit, return the final counters; RuntimeError if it failed."""
        assert self.proc is not None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.returncode = self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
            raise RuntimeError("proxy did not stop on SIGTERM:\n" + "\n".join(self.lines)) from None
        if self.returncode != 0:
            raise RuntimeError(f"proxy exited {self.returncode}:\n" + "\n".join(self.lines))
        stats = self.stats()
        if stats.get("running") is not False:
            raise RuntimeError("proxy exited without writing its final counters")
        return stats

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None) -> None:
        p = self.proc
        if p is not None and p.poll() is None:
            p.kill()
            p.wait(5)
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None
