"""The live view: a plain WebSocket client (``websockets``) speaking ``foxglove.sdk.v1`` receives the
log's records while a real lockstep SITL mission runs (``tvpomdp-hil demo --live 0``).

Every wait is bounded: the client's connect and each receive have a timeout, and the mission has a
short time limit.
"""

from __future__ import annotations

import asyncio
import json
import queue
import socket
import struct
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import pytest
import websockets
from mcap.reader import make_reader

from tvpomdp_hil.errors import ConfigError
from tvpomdp_hil.live import LIVE_TOPICS, LiveView
from tvpomdp_hil.mcaplog.writer import encode_json
from tvpomdp_hil.records import GpsFix

CLI = str(Path(sys.executable).parent / "tvpomdp-hil")
SUBPROTOCOL = "foxglove.sdk.v1"
SUBSCRIBED = ("/fix", "/estimate", "/decision", "/truth/position")
RECV_TIMEOUT_S = 20.0


async def advertised(ws: websockets.ClientConnection, wanted: set[str]) -> dict[str, dict]:
    """Read serverInfo and advertise messages until every wanted topic is advertised."""
    channels: dict[str, dict] = {}
    while not wanted <= channels.keys():
        msg = json.loads(await asyncio.wait_for(ws.recv(), RECV_TIMEOUT_S))
        if msg["op"] == "advertise":
            channels.update({c["topic"]: c for c in msg["channels"]})
    return channels


async def subscribe(ws: websockets.ClientConnection, channels: dict[str, dict], names: tuple[str, ...]) -> dict[int, str]:
    """Subscribe to ``names``; returns subscription id -> topic."""
    subs = {i: t for i, t in enumerate(names, start=1)}
    await ws.send(json.dumps({"op": "subscribe",
                              "subscriptions": [{"id": i, "channelId": channels[t]["id"]} for i, t in subs.items()]}))
    return subs


def message_data(frame: bytes) -> tuple[int, int, bytes]:
    """A binary MessageData frame: (subscription id, log time ns, payload)."""
    op, sub_id, t_ns = struct.unpack_from("<BIQ", frame, 0)
    assert op == 1, f"binary opcode {op} is not MessageData"
    return sub_id, t_ns, frame[13:]


FIX = GpsFix(2_000_000_000, 40.5, -88.5, 210.0, 1.5)


def test_live_view_sends_a_logged_record_only_to_subscribers() -> None:
    """In-process: the advertised channels carry the log's schema names; a typed record reaches a subscriber
    on its type's topic as the log's JSON bytes of its log form."""

    async def client(view: LiveView) -> tuple[dict[str, dict], tuple[int, int, bytes]]:
        async with websockets.connect(view.url, subprotocols=[SUBPROTOCOL], open_timeout=10) as ws:
            channels = await advertised(ws, set(LIVE_TOPICS))
            view(GpsFix(1_000, 40.0, -88.0, 200.0), 1_000)  # nobody subscribed yet: not sent
            assert view.sent == {}
            await subscribe(ws, channels, ("/fix",))
            deadline = time.monotonic() + RECV_TIMEOUT_S
            while not view.sent and time.monotonic() < deadline:  # until the server has the subscription
                view(FIX, 2_000_000_000)
                await asyncio.sleep(0.05)
            frame = await asyncio.wait_for(ws.recv(), RECV_TIMEOUT_S)
            assert isinstance(frame, bytes)
            return channels, message_data(frame)

    with LiveView(0) as view:
        assert view.url == f"ws://127.0.0.1:{view.port}" and view.port > 0
        channels, (sub_id, t_ns, payload) = asyncio.run(client(view))
    assert channels["/fix"]["schemaName"] == "foxglove.LocationFix"
    assert channels["/event"]["schemaName"] == "foxglove.Log"
    assert channels["/decision"]["schemaName"] == "tvpomdp.Decision"
    assert {c["encoding"] for c in channels.values()} == {"json"}
    assert payload == encode_json(FIX.to_log())
    fix = json.loads(payload)
    assert sub_id == 1 and t_ns == 2_000_000_000
    assert (fix["latitude"], fix["longitude"], fix["altitude"]) == (40.5, -88.5, 210.0)
    assert fix["timestamp"] == {"sec": 2, "nsec": 0}


def test_live_port_in_use_is_a_config_error_naming_it() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        with pytest.raises(ConfigError, match=f"--live {port}"):
            LiveView(port)
    with pytest.raises(ConfigError, match="0..65535"):
        LiveView(70000)


def _stderr_lines(proc: subprocess.Popen[str]) -> queue.Queue[str]:
    q: queue.Queue[str] = queue.Queue()

    def pump() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            q.put(line)

    threading.Thread(target=pump, daemon=True).start()
    return q


def _live_url(lines: queue.Queue[str], proc: subprocess.Popen[str], timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            line = lines.get(timeout=0.5)
        except queue.Empty:
            assert proc.poll() is None, f"demo exited ({proc.returncode}) before serving the live view"
            continue
        if line.startswith("live view: ws://"):
            return line.split()[2]
    raise AssertionError("demo printed no live view URL")


async def _watch(url: str) -> tuple[dict[str, dict], list[tuple[str, int, bytes]]]:
    """Subscribe to SUBSCRIBED and collect MessageData until the server closes (mission over) or goes quiet."""
    got: list[tuple[str, int, bytes]] = []
    async with websockets.connect(url, subprotocols=[SUBPROTOCOL], open_timeout=30) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        channels = await advertised(ws, set(SUBSCRIBED))
        subs = await subscribe(ws, channels, SUBSCRIBED)
        for _ in range(1_000_000):  # bounded; ends on close or a receive timeout
            try:
                frame = await asyncio.wait_for(ws.recv(), RECV_TIMEOUT_S)
            except (websockets.ConnectionClosed, TimeoutError):
                break
            if isinstance(frame, bytes):
                sub_id, t_ns, payload = message_data(frame)
                got.append((subs[sub_id], t_ns, payload))
    return channels, got


@pytest.mark.slow
def test_client_receives_the_logged_records_during_a_sitl_mission(tmp_path: Path) -> None:
    log = tmp_path / "live.mcap"
    proc = subprocess.Popen(
        [CLI, "demo", "--live", "0", "--duration", "60", "--no-progress", "--json", "--log", str(log)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
    )
    try:
        url = _live_url(_stderr_lines(proc), proc, timeout_s=60)
        assert url.startswith("ws://127.0.0.1:")
        channels, got = asyncio.run(_watch(url))
        out, _ = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)
    assert proc.returncode == 0, out
    summary = json.loads(out.strip().splitlines()[-1])

    counts = Counter(topic for topic, _, _ in got)
    print(f"live messages received per topic: {dict(counts)}")
    for topic in ("/fix", "/estimate", "/decision", "/truth/position"):
        assert counts[topic] > 0, f"no {topic} message reached the client: {dict(counts)}"

    # every message the client got is a record of the log: same topic, log time and JSON bytes
    with log.open("rb") as f:
        logged = [(ch.topic, m.log_time, bytes(m.data))
                  for _, ch, m in make_reader(f).iter_messages(topics=list(SUBSCRIBED), log_time_order=False)]
    assert set(got) <= set(logged)
    assert counts["/decision"] <= summary["decisions"]
    # once subscribed, the client missed nothing: it got the log's tail of each topic, in order
    for topic in SUBSCRIBED:
        mine = [r for r in got if r[0] == topic]
        theirs = [r for r in logged if r[0] == topic]
        assert 0 < len(mine) <= len(theirs) and mine == theirs[len(theirs) - len(mine):], topic
    assert channels["/fix"]["schemaName"] == "foxglove.LocationFix"


def test_demo_live_on_a_busy_port_is_one_line_and_exit_2(tmp_path: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        out = subprocess.run([CLI, "demo", "--live", str(port), "--no-progress"], capture_output=True, text=True,
                             timeout=120, cwd=tmp_path)
    assert out.returncode == 2, out
    assert f"--live {port}: cannot serve on 127.0.0.1:{port}" in out.stderr and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert not (tmp_path / "logs").exists()  # nothing started: no SITL, no log
