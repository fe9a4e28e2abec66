"""Run a SITL in its own process for tests and experiments, and talk to it as a pymavlink GCS.

>>> with SitlProcess(["--vehicle", "usv", "--speedup", "5"]) as sitl:   # doctest: +SKIP
...     url = sitl.tcp_url   # "tcp:127.0.0.1:PORT", ready for mavutil.mavlink_connection

The process binds ephemeral ports (``tcpin:127.0.0.1:0`` unless ``--link`` is given) and the links it
printed are parsed; it is killed on exit, whatever happens. :class:`Gcs` is a small pymavlink
ground station (imported lazily: the SITL process itself never loads ``mavutil``).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType

from .mavlink import mavlink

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


class Gcs:
    """A pymavlink GCS (sysid 255/190 by default) sending HEARTBEAT at 1 Hz of *simulated* time (pass the
    SITL's speed-up); waits are bounded in wall time, :meth:`sim_s` reads the vehicle's clock."""

    def __init__(self, url: str, speedup: float = 1.0, sysid: int = 255, target: int = 1) -> None:
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink import mavutil  # the test side only; the SITL itself never uses mavutil

        self.m = mavutil.mavlink_connection(url, source_system=sysid, source_component=190, dialect="ardupilotmega")
        self.target = target  # the vehicle's sysid
        self.hb_period = 1.0 / speedup
        self._last_hb = 0.0
        self.last_hb_sim_s = 0.0
        self.heartbeats = True
        self.boot_ms = 0
        self.texts: list[tuple[int, str]] = []  # reassembled from chunks
        self._chunks: dict[int, list[str]] = {}

    def close(self) -> None:
        self.m.close()

    def pump(self, timeout: float = 0.05) -> mavlink.MAVLink_message | None:
        now = time.monotonic()
        if self.heartbeats and now - self._last_hb >= self.hb_period:
            self._last_hb = now
            self.m.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4)
            self.last_hb_sim_s = self.sim_s()
        msg = self.m.recv_match(blocking=True, timeout=timeout)
        if msg is None:
            return None
        if msg.get_type() == "BAD_DATA":
            return None
        ms = getattr(msg, "time_boot_ms", None)
        if ms is not None and msg.get_srcSystem() == self.target:
            self.boot_ms = max(self.boot_ms, int(ms))
        if msg.get_type() == "STATUSTEXT":
            if msg.id == 0:
                self.texts.append((msg.severity, msg.text))
            else:
                parts = self._chunks.setdefault(msg.id, [])
                parts.append(msg.text)
                if len(msg.text) < 50:
                    self.texts.append((msg.severity, "".join(self._chunks.pop(msg.id))))
        return msg

    def wait(self, pred: Callable[[mavlink.MAVLink_message], bool] | str, timeout: float = 10.0,
             each: Callable[[], None] | None = None) -> mavlink.MAVLink_message:
        """First message satisfying ``pred`` (or of type ``pred``) within ``timeout`` wall seconds."""
        test = (lambda m: m.get_type() == pred) if isinstance(pred, str) else pred
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            if each is not None:
                each()
            m = self.pump()
            if m is not None and test(m):
                return m
        raise AssertionError(f"timed out waiting for {pred}")

    def fine_clock(self) -> None:
        """SYSTEM_TIME at 10 Hz, so :meth:`sim_s` resolves 0.1 s of simulated time."""
        assert self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, 100_000) == 0
        self.wait("SYSTEM_TIME", 5)

    def sim_s(self) -> float:
        return self.boot_ms / 1000.0

    def command(self, cmd: int, *p: float, timeout: float = 5.0) -> int:
        params = list(p) + [0.0] * (7 - len(p))
        self.m.mav.command_long_send(self.target, 1, cmd, 0, *params)
        ack = self.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd, timeout)
        return int(ack.result)

    def set_mode(self, mode: int) -> int:
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, 1, mode)

    def heartbeat(self, pred: Callable[[mavlink.MAVLink_message], bool], timeout: float = 10.0) -> mavlink.MAVLink_message:
        return self.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == self.target and pred(m), timeout)

    def wait_ready(self) -> None:
        self.wait(lambda m: m.get_type() == "SYS_STATUS" and m.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK, 15)

    def text(self, needle: str, timeout: float = 10.0, each: Callable[[], None] | None = None) -> tuple[int, str]:
        """The next (severity, text) containing ``needle`` (chunked texts reassembled)."""
        start = len(self.texts)
        found: list[tuple[int, str]] = []

        def hit(m: mavlink.MAVLink_message) -> bool:
            found.extend(t for t in self.texts[start:] if needle in t[1])
            return bool(found)

        self.wait(hit, timeout, each)
        return found[0]

    def set_param(self, name: str, value: float, ptype: int = mavlink.MAV_PARAM_TYPE_REAL32) -> mavlink.MAVLink_message:
        self.m.mav.param_set_send(self.target, 1, name.encode(), value, ptype)
        return self.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, 5)

    def velocity(self, vn: float, ve: float, mask: int = 0x0DE7) -> None:
        self.m.mav.set_position_target_local_ned_send(0, self.target, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0, vn, ve, 0, 0, 0, 0, 0, 0)


class SimWatcher:
    """Reads one SITL TCP link without sending; records (wall, sim time) whenever simulated time grows.

    In lockstep the SITL's clock moves only when the controller asks, so this is the controller's
    progress on the wall clock (crash-safety tests, soak benches).
    """

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=5.0)
        self.sock.settimeout(0.2)
        self.mav = mavlink.MAVLink(None, 250, 190)
        self.mav.robust_parsing = True
        self.history: list[tuple[float, float]] = []
        self.sim_s = -1.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(1 << 16)
            except TimeoutError:
                continue
            except OSError:
                return
            if not data:
                return
            now = time.monotonic()
            for m in self.mav.parse_buffer(data) or []:
                if m.get_type() == "GPS_RAW_INT":
                    s = m.time_usec / 1e6
                else:
                    ms = getattr(m, "time_boot_ms", None)
                    if not isinstance(ms, int):
                        continue
                    s = ms / 1e3
                if s > self.sim_s:
                    self.sim_s = s
                    self.history.append((now, s))

    def wall_at(self, sim_s: float) -> float | None:
        """Wall time at which the SITL's clock was first seen at or past ``sim_s``."""
        for wall, s in self.history:
            if s >= sim_s - 1e-6:
                return wall
        return None

    def close(self) -> None:
        self._stop.set()
        try:
            self.sock.close()
        except OSError:
            pass
        self._thread.join(2.0)
