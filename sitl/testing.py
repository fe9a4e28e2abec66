"""Run a SITL in its own process for tests and experiments (no pymavlink here).

>>> with SitlProcess(["--vehicle", "usv", "--speedup", "5"]) as sitl:   # doctest: +SKIP
...     url = sitl.tcp_url   # "tcp:127.0.0.1:PORT", ready for mavutil.mavlink_connection

The process binds ephemeral ports (``tcpin:127.0.0.1:0`` unless ``--link`` is given) and the links it
printed are parsed; it is killed on exit, whatever happens.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType

ROOT = Path(__file__).resolve().parent.parent


class SitlProcess:
    def __init__(self, args: Sequence[str], *, startup_timeout_s: float = 20.0, python: str | None = None) -> None:
        a = list(args)
        if "--link" not in a:
            a += ["--link", "tcpin:127.0.0.1:0"]
        self.args = a
        self.startup_timeout_s = startup_timeout_s
        self.python = python or sys.executable
        self.proc: subprocess.Popen[str] | None = None
        self.links: list[str] = []
        self.lines: list[str] = []
        self._ready = threading.Event()

    def __enter__(self) -> SitlProcess:
        env = dict(os.environ)
        env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
        self.proc = subprocess.Popen(
            [self.python, "-m", "sitl", *self.args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            env=env, cwd=str(ROOT),
        )
        threading.Thread(target=self._reader, daemon=True).start()
        if not self._ready.wait(self.startup_timeout_s):
            self.__exit__(None, None, None)
            raise RuntimeError("SITL did not start:\n" + "\n".join(self.lines))
        if self.proc.poll() is not None and not self.links:
            raise RuntimeError("SITL exited:\n" + "\n".join(self.lines))
        return self

    def _reader(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            self.lines.append(line)
            if line.startswith("sitl: link "):
                self.links.append(line.split(" ", 2)[2])
            if line.startswith("sitl: ready") or line.startswith("sitl: error"):
                self._ready.set()
        self._ready.set()

    def url(self, kind: str = "tcpin") -> str:
        """The first link of ``kind`` in the client's mavutil form (tcpin → tcp:, udpin → udpout:)."""
        for link in self.links:
            k, host, port = link.split(":")
            if k == kind:
                return {"tcpin": "tcp", "udpin": "udpout", "udpout": "udpin"}[k] + f":{host}:{port}"
        raise KeyError(f"no {kind} link among {self.links}")

    @property
    def tcp_url(self) -> str:
        return self.url("tcpin")

    @property
    def port(self) -> int:
        return int(self.tcp_url.rsplit(":", 1)[1])

    def wait(self, timeout_s: float) -> int | None:
        assert self.proc is not None
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            return None

    def stop(self, timeout_s: float = 5.0) -> int | None:
        p = self.proc
        if p is None or p.poll() is not None:
            return None if p is None else p.returncode
        p.terminate()
        t0 = time.monotonic()
        while p.poll() is None and time.monotonic() - t0 < timeout_s:
            time.sleep(0.02)
        if p.poll() is None:
            p.kill()
            p.wait(5)
        return p.returncode

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None) -> None:
        self.stop()
