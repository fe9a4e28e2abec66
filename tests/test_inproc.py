"""The in-process lockstep transport: pipes, the SITL inside the controller's process, same logs.

The equivalence test flies one short lockstep mission twice, with the SITL as its own process over
loopback TCP and with the SITL in this process over ``inproc:`` pipes, and compares the decoded
records of every MCAP topic. Only wall-clock values may differ (listed in :data:`WALL_CLOCK_FIELDS`).
"""

from __future__ import annotations

import collections
import hashlib
from pathlib import Path
from typing import Any

import pytest

from sitl.cli import InprocSitl
from sitl.testing import SitlProcess
from tvpomdp_hil.controller import BrainSettings
from tvpomdp_hil.errors import ConfigError, LinkError
from tvpomdp_hil.mav.link import connect, offline_link
from tvpomdp_hil.mcaplog.reader import LogReader
from tvpomdp_hil.profiles import load_profile
from tvpomdp_hil.scenarios import load_scenario
from tvpomdp_hil.session import RunOptions, run_mission
from tvpomdp_hil.transport import parse_url, pipe

EPOCH = "1767225600"  # SYSTEM_TIME carries the SITL's UNIX epoch: fixed, or it is the wall clock
WALL_CLOCK_FIELDS = {
    # the decision's computing time, measured on the wall clock of the controller
    "/decision": {"latency_ms"},
}
#: run metadata that names the wall clock or the transport itself
WALL_CLOCK_METADATA = {"run": {"started_utc", "connect"},
                       "summary": {"decision_latency_ms_p50", "decision_latency_ms_p99"}}


# ------------------------------------------------------------------ the pipe itself

def test_pipe_hands_bytes_over_and_runs_the_server_when_the_client_waits() -> None:
    calls: list[int] = []
    lst = pipe.listen("test-pipe-basic")
    try:
        client = pipe.connect("test-pipe-basic")
        (server,) = lst.accept()

        def pump() -> None:
            calls.append(server.pending)
            data = server.recv()
            if data:
                server.write(data[::-1])

        lst.pump = client.pump = pump
        assert client.write(b"abc") is True
        assert client.recv() == b""  # nothing until the server ran
        assert client.wait_readable(0.0) and calls == [3]
        assert client.recv() == b"cba"
        assert not client.wait_readable(0.0) and calls == [3, 0]  # ran, had nothing to say
        server.close()
        assert client.eof and client.write(b"x") is False  # a closed peer drops the bytes
    finally:
        lst.close()
    with pytest.raises(LinkError, match="test-pipe-basic"):
        pipe.connect("test-pipe-basic")  # unregistered at close


def test_a_server_that_raises_ends_the_stream_not_the_client(capsys: pytest.CaptureFixture[str]) -> None:
    lst = pipe.listen("test-pipe-crash")
    try:
        client = connect("inproc:test-pipe-crash")  # a real Link on top: it must see EOF, not the error
        (server,) = lst.accept()

        def pump() -> None:
            raise ZeroDivisionError("physics blew up")

        client._conn.pump = pump
        client.send(client._mav.heartbeat_encode(6, 8, 0, 0, 4))
        assert client.recv(0.0) is None and client.eof
        assert isinstance(client._conn.pump_error, ZeroDivisionError) and server.closed
        assert "physics blew up" in capsys.readouterr().err
        assert client.recv(0.01) is None  # and it stays quiet, without raising
        client.close()
    finally:
        lst.close()


def test_pipe_names_are_checked_and_unique() -> None:
    with pytest.raises(LinkError, match="inproc:NAME"):
        parse_url("inproc:has space")
    with pytest.raises(LinkError, match="inproc:nobody: no in-process server"):
        connect("inproc:nobody")
    lst = pipe.listen("test-pipe-taken")
    try:
        with pytest.raises(LinkError, match="already listening"):
            pipe.listen("test-pipe-taken")
    finally:
        lst.close()


def test_inproc_sitl_needs_lockstep_and_no_link() -> None:
    with pytest.raises(ConfigError, match="--lockstep"):
        InprocSitl(["--vehicle", "usv"])
    with pytest.raises(ConfigError, match="--link"):
        InprocSitl(["--lockstep", "--link", "tcpin:127.0.0.1:0"])


def test_inproc_sitl_steps_only_on_timesync_and_signs_its_frames(tmp_path: Path) -> None:
    from tvpomdp_hil.mav.vehicle import Vehicle

    key = hashlib.sha256(b"inproc test").digest()
    (tmp_path / "key").write_bytes(key)
    args = ["--vehicle", "usv", "--scenario", "usv-s2", "--lockstep", "--epoch", EPOCH,
            "--signing-key", str(tmp_path / "key")]
    with InprocSitl(args, name="test-inproc-signed") as sitl:
        assert sitl.url == "inproc:test-inproc-signed"
        link = connect(sitl.url, signing_key=key, signing_link_id=1)
        frames: list[bytes] = []
        link.add_tap(lambda f: frames.append(f.data) if f.direction == "in" else None)
        v = Vehicle(link, lockstep=True)
        link.send(link._mav.heartbeat_encode(6, 8, 0, 0, 4))
        hello = link.recv_all(0.0)  # the HEARTBEAT to a new client's first packet, time still frozen
        assert [m.get_type() for m in hello] == ["HEARTBEAT"]
        assert sitl.server is not None and sitl.server.sim.now_us == 0
        assert v.step() == 100_000_000 and v.step() == 200_000_000  # one 100 ms frame per TIMESYNC
        assert frames and all(f[0] == 0xFD and f[2] & 0x01 for f in frames)  # MAVLink 2, signed
        assert link.stats.bad_frames == 0
        unsigned = connect(sitl.url)  # signing is enforced on this link: an unsigned TIMESYNC is dropped
        unsigned.send(unsigned._mav.timesync_encode(0, 1))
        heard = unsigned.recv_all(0.0)
        assert [m.get_type() for m in heard] == ["HEARTBEAT"]  # the hello to a new peer (signed), no reply
        assert sitl.server.sim.now_us == 200_000  # µs: the unsigned request moved nothing
        unsigned.close()
        link.close()
    assert any(line.startswith("sitl: stopped at sim 0.200 s") for line in sitl.lines)


# ------------------------------------------------------------------ same seed, same logs

def _fly(url: str, log: Path) -> dict[str, Any]:
    scenario = load_scenario("usv-s2")
    options = RunOptions(connect_url=url, duration_s=60.0, brain=BrainSettings(seed=3), lockstep=True,
                         log_path=log, scenario=scenario.name)
    return run_mission(load_profile(scenario.vehicle), scenario.mission, options).summary


def _records(log: Path) -> dict[str, list[Any]]:
    by_topic: dict[str, list[Any]] = collections.defaultdict(list)
    for rec in LogReader(log).read_all():  # log_time_ns is the controller's wall clock: not compared
        data = rec.data
        if isinstance(data, dict):
            data = {k: v for k, v in data.items() if k not in WALL_CLOCK_FIELDS.get(rec.topic, ())}
        by_topic[rec.topic].append(data)
    return dict(by_topic)


def _metadata(log: Path) -> dict[str, dict[str, str]]:
    meta = LogReader(log).read_metadata()
    return {name: {k: v for k, v in values.items() if k not in WALL_CLOCK_METADATA.get(name, ())}
            for name, values in meta.items()}


@pytest.mark.slow
def test_inproc_and_process_runs_log_the_same_records(tmp_path: Path) -> None:
    sitl_args = ["--vehicle", "usv", "--scenario", "usv-s2", "--seed", "3", "--lockstep", "--epoch", EPOCH,
                 "--max-wall-s", "300"]
    with SitlProcess(sitl_args) as proc:
        process_summary = _fly(proc.tcp_url, tmp_path / "process.mcap")
    with InprocSitl(sitl_args, name="test-inproc-equal") as sitl:
        inproc_summary = _fly(sitl.url, tmp_path / "inproc.mcap")

    a, b = _records(tmp_path / "process.mcap"), _records(tmp_path / "inproc.mcap")
    assert set(a) == set(b)
    for topic in ("/fix", "/estimate", "/decision", "/setpoint", "/truth/T", "/truth/position",
                  "/mavlink/in", "/mavlink/out"):
        assert a.get(topic), f"{topic}: nothing logged"
    for topic in sorted(a):
        assert len(a[topic]) == len(b[topic]), topic
        for i, (x, y) in enumerate(zip(a[topic], b[topic], strict=True)):
            assert x == y, f"{topic} record {i} differs"
    # the raw frames decode to a real conversation, not empty records
    parsed = offline_link().feed(b"".join(a["/mavlink/in"]))
    assert {"HEARTBEAT", "GPS_RAW_INT", "TIMESYNC"} <= {m.get_type() for m in parsed}
    assert _metadata(tmp_path / "process.mcap") == _metadata(tmp_path / "inproc.mcap")
    wall = {"decision_latency_ms_p50", "decision_latency_ms_p99"}
    assert {k: v for k, v in process_summary.items() if k not in wall} == \
        {k: v for k, v in inproc_summary.items() if k not in wall}
    assert inproc_summary["fixes"] >= 590 and inproc_summary["duration_s"] == pytest.approx(60.0, abs=0.2)


def test_a_sitl_process_refuses_inproc_links(capsys: pytest.CaptureFixture[str]) -> None:
    from sitl.cli import main

    assert main(["--link", "inproc:alone", "--lockstep"]) == 2  # nobody could ever connect to it
    assert "same process only" in capsys.readouterr().err


def test_the_experiment_workers_transport_comes_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    from tvpomdp_hil.experiment.worker import TRANSPORT_ENV, transport_choice

    monkeypatch.delenv(TRANSPORT_ENV, raising=False)
    assert transport_choice() == "inproc"
    monkeypatch.setenv(TRANSPORT_ENV, "process")
    assert transport_choice() == "process"
    monkeypatch.setenv(TRANSPORT_ENV, "carrier-pigeon")
    with pytest.raises(ConfigError, match="TVPOMDP_EXPERIMENT_TRANSPORT='carrier-pigeon'"):
        transport_choice()


@pytest.mark.slow
def test_forked_runs_give_the_spawned_workers_rows_and_are_killed_at_their_limit(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import time

    from tvpomdp_hil.experiment import worker
    from tvpomdp_hil.experiment.report import METRIC_COLUMNS
    from tvpomdp_hil.experiment.spec import plan_runs, select_scenarios

    monkeypatch.delenv(worker.TRANSPORT_ENV, raising=False)
    spec = plan_runs(select_scenarios(None, ["usv-s2"]), ["mpse"], [1], tmp_path, duration_s=30.0)[0]
    forked, spawned = worker._attempt_forked(spec), worker._attempt_spawned(spec, None)
    assert forked["status"] == spawned["status"] == "ok", (forked, spawned)
    assert {c: forked[c] for c in METRIC_COLUMNS} == {c: spawned[c] for c in METRIC_COLUMNS}
    assert forked["fixes"] >= 290

    started: list[int] = []
    real_start = worker._ForkedRun.__init__

    def remember(self: worker._ForkedRun, proc: object) -> None:
        real_start(self, proc)
        started.append(self.pid)

    monkeypatch.setattr(worker._ForkedRun, "__init__", remember)
    long_run = plan_runs(select_scenarios(None, ["usv-s2"]), ["mpse"], [1], tmp_path, duration_s=600.0)[0]
    monkeypatch.setattr(worker, "GRACE_S", 0.3 - long_run.wall_limit_s)  # the launcher gives up after 0.3 s
    row = worker._attempt_forked(long_run)  # a run of several seconds at least: only the kill ends it so soon
    assert row["status"] == "failed" and row["error"].startswith("killed:"), row
    assert started
    stat = Path(f"/proc/{started[0]}/stat")
    deadline = time.monotonic() + 1.0
    while stat.exists() and time.monotonic() < deadline:  # gone, or a zombie its fork server has yet to reap
        try:
            if stat.read_text().rsplit(")", 1)[1].split()[0] == "Z":
                break
        except (OSError, IndexError):
            break
        time.sleep(0.05)
    else:
        assert not stat.exists(), "the killed run is still running"
