"""Fuzzing: random and mutated MAVLink into the controller's receive path and the SITL; malformed
profiles, scenarios, schedules and mission files into the loaders.

The MAVLink corpus generator is ``bench/fuzz_mavlink.py`` (which runs the long version, ≥100k
frames per target). Here each target gets a seeded corpus of a few thousand frames; the loaders get
hypothesis-generated documents and mutations of the shipped files. Nothing may raise except the
project's ConfigError naming the file.
"""

from __future__ import annotations

import importlib.util
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tvpomdp_hil.errors import ConfigError, TvpomdpError
from tvpomdp_hil.geodesy import GeoOrigin
from tvpomdp_hil.mav.link import offline_link
from tvpomdp_hil.missionfiles import load_mission_file, write_plan, write_wpl
from tvpomdp_hil.missions import track_mission
from tvpomdp_hil.profiles import VEHICLES_DIR, load_profile
from tvpomdp_hil.scenarios import SCENARIOS_DIR, load_scenario
from tvpomdp_hil.schedules import load_schedule

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("fuzz_mavlink", ROOT / "bench" / "fuzz_mavlink.py")
assert _spec is not None and _spec.loader is not None
fz = importlib.util.module_from_spec(_spec)
sys.modules["fuzz_mavlink"] = fz
_spec.loader.exec_module(fz)


@pytest.fixture(scope="module")
def corpus() -> list[tuple[str, bytes]]:
    return list(fz.Corpus(np.random.default_rng(20261212)).frames(12_000))


def assert_clean(tally: Any) -> None:
    assert tally.crashes == 0, tally.crash_examples
    assert not tally.violations, tally.violations[:5]


# ------------------------------------------------------------------ MAVLink into the controller
def test_link_feed_isolated_frames(corpus: list[tuple[str, bytes]]) -> None:
    tally = fz.Tally()
    fz.fuzz_isolated(corpus, tally)
    assert_clean(tally)
    out = tally.outcome
    assert sum(out.values()) == len(corpus) == tally.total  # every frame has exactly one outcome
    assert tally.link_stats["frames_in"] == tally.messages
    assert tally.link_stats["bytes_in"] == sum(len(d) for _, d in corpus)
    assert tally.link_stats["bad_frames"] >= out["rejected"] > 0 and out["unknown"] > 0 and out["pending"] > 0
    for kind in fz.MUST_REJECT:
        assert tally.by_kind[kind]["accepted"] == 0
    for kind in ("valid", "valid_v1", "signed", "targeted"):
        assert tally.by_kind[kind]["accepted"] == tally.sent[kind]
    assert tally.by_kind["unknown_id"]["unknown"] == tally.sent["unknown_id"]


def test_signing_link_accepts_only_good_signatures(corpus: list[tuple[str, bytes]]) -> None:
    tally = fz.Tally()
    fz.fuzz_isolated(corpus[:6000], tally, key=fz.KEY)
    assert_clean(tally)
    by = tally.by_kind
    assert by["signed"]["accepted"] == tally.sent["signed"] > 0
    for kind in ("valid", "valid_v1", "wrong_key", "bad_signature", "targeted"):
        assert by[kind]["accepted"] == 0 and by[kind]["rejected"] + by[kind]["pending"] == tally.sent[kind], kind


def test_link_stream_survives_and_resynchronises(corpus: list[tuple[str, bytes]]) -> None:
    tally = fz.Tally()
    assert fz.fuzz_stream(corpus, tally) == 20
    assert_clean(tally)
    assert tally.link_stats["frames_in"] == tally.messages + 20
    assert tally.link_stats["bad_frames"] > 1000


def test_vehicle_pump_survives_fuzzed_telemetry(corpus: list[tuple[str, bytes]]) -> None:
    tally = fz.Tally()
    assert fz.fuzz_vehicle(corpus, tally) == 20
    assert_clean(tally)
    assert tally.messages > 100  # decoders really ran on random field values


def test_loopback_socket_into_link_and_vehicle(corpus: list[tuple[str, bytes]]) -> None:
    tally = fz.Tally()
    assert fz.fuzz_socket(corpus[:6000], tally) == 20
    assert_clean(tally)
    assert tally.link_stats["bad_frames"] > 0


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(min_size=0, max_size=400), max_size=8))
def test_arbitrary_chunks_never_raise(chunks: list[bytes]) -> None:
    link = offline_link()
    n = 0
    for c in chunks:
        n += len(link.feed(c))
    s = link.stats
    assert s.bytes_in == sum(map(len, chunks)) and s.frames_in == n and s.parser_errors == 0


# ------------------------------------------------------------------ MAVLink into the SITL
@pytest.mark.timeout(120)
def test_sitl_survives_fuzz_and_keeps_answering() -> None:
    frames = list(fz.Corpus(np.random.default_rng(7)).frames(8000))
    tally = fz.Tally()
    alive, deaths = fz.fuzz_sitl(frames, tally)
    assert deaths == [] and tally.crashes == 0
    assert alive == 3


@pytest.mark.timeout(60)
def test_sitl_survives_out_of_range_set_home() -> None:
    """Regression: DO_SET_HOME at latitude 1000 deg once killed the SITL (struct.error packing HOME_POSITION)."""
    from sitl.testing import SitlProcess
    from tvpomdp_hil.mav.dialect import mavutil

    with SitlProcess(["--vehicle", "usv", "--max-wall-s", "30"]) as s:
        g = mavutil().mavlink_connection(s.tcp_url, source_system=255, source_component=190)
        try:
            g.wait_heartbeat(timeout=10)
            g.mav.command_long_send(1, 1, 179, 0, 0, 0, 0, 0, 1000.0, 10.0, 0)
            time.sleep(1.5)
            assert s.proc is not None and s.proc.poll() is None
        finally:
            g.close()


# ------------------------------------------------------------------ loaders
SHIPPED_TOML = sorted(VEHICLES_DIR.glob("*.toml")) + sorted(SCENARIOS_DIR.glob("*.toml"))
ORIGIN = GeoOrigin(-35.363261, 149.165230, 584.0)

toml_scalars = st.one_of(
    st.integers(min_value=-(2**63), max_value=2**63 - 1), st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(), st.text(max_size=20), st.sampled_from(["usv", "rover", "boat", "track", "corridor", "linear",
                                                          "sigmoid", "gaussian", "sinusoid", "constant"]),
)
toml_values = st.recursive(toml_scalars, lambda inner: st.lists(inner, max_size=4)
                           | st.dictionaries(st.sampled_from(["a", "form", "start", "end", "value"]), inner, max_size=3),
                           max_leaves=8)


def toml_literal(v: Any) -> str:
    """A TOML literal for ``v`` (floats nan/inf included)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_literal(x) for x in v) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {toml_literal(x)}" for k, x in v.items()) + "}"


def key_value_lines(text: str) -> list[int]:
    return [i for i, ln in enumerate(text.splitlines()) if "=" in ln and not ln.lstrip().startswith(("#", "["))]


@st.composite
def mutated_toml(draw: st.DrawFn) -> tuple[str, bytes]:
    path = draw(st.sampled_from(SHIPPED_TOML))
    lines = path.read_text().splitlines()
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["value", "delete", "duplicate", "rename", "truncate", "bytes", "header"]))
        kv = key_value_lines("\n".join(lines))
        if op == "value" and kv:
            i = draw(st.sampled_from(kv))
            key = lines[i].split("=", 1)[0]
            lines[i] = f"{key}= {toml_literal(draw(toml_values))}"
        elif op == "delete" and lines:
            del lines[draw(st.integers(0, len(lines) - 1))]
        elif op == "duplicate" and lines:
            i = draw(st.integers(0, len(lines) - 1))
            lines.insert(i, lines[i])
        elif op == "rename" and kv:
            i = draw(st.sampled_from(kv))
            lines[i] = draw(st.sampled_from(["x", "kind", "form", "start", "waypoints"])) + " =" + lines[i].split("=", 1)[1]
        elif op == "header":
            lines.insert(draw(st.integers(0, len(lines))), draw(st.sampled_from(
                ["[vehicle]", "[[schedule.piece]]", "[mission]", "[schedule]", "[[actions]]", "[gps.x]"])))
        elif op == "truncate":
            text = "\n".join(lines)
            lines = text[: draw(st.integers(0, len(text)))].splitlines()
    data = "\n".join(lines).encode()
    if draw(st.booleans()) and draw(st.integers(0, 9)) == 0:
        k = draw(st.integers(0, len(data)))
        data = data[:k] + draw(st.binary(min_size=1, max_size=8)) + data[k:]
    return path.stem, data


KNOWN_LOADER_BUGS: dict[tuple[str, str], str] = {}
"""Loader bugs found by this fuzzing and not fixed yet, as (exception type, function) → description.
The fuzz tests tolerate exactly these signatures, so they keep hunting for new ones. Empty: the two
found so far (a non-object ``mission`` in a .plan, an overflowing action grid) are fixed and have
regression tests below."""


def _known_bug(exc: BaseException) -> str | None:
    tb = exc.__traceback__
    while tb is not None and tb.tb_next is not None:
        tb = tb.tb_next
    where = tb.tb_frame.f_code.co_name if tb is not None else ""
    return KNOWN_LOADER_BUGS.get((type(exc).__name__, where))


def expect_config_error_naming(path: Path, load: Any) -> None:
    try:
        load(path)
    except TvpomdpError as e:  # ConfigError (or another project error): must name the file
        assert str(path) in str(e), f"error does not name the file: {e}"
    except Exception as e:
        if _known_bug(e) is None:
            raise


LOADERS = {"profile": load_profile, "scenario": load_scenario, "schedule": lambda p: load_schedule(str(p))}
FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@FUZZ
@given(mutated_toml(), st.sampled_from(sorted(LOADERS)))
def test_mutated_shipped_toml_only_config_errors(tmp_path: Path, case: tuple[str, bytes], loader: str) -> None:
    name, data = case
    p = tmp_path / f"{name}.toml"
    p.write_bytes(data)
    expect_config_error_naming(p, LOADERS[loader])


@FUZZ
@given(st.dictionaries(st.sampled_from(["vehicle", "scenario", "schedule", "actions", "dynamics", "gps", "mission",
                                        "disturbance", "decision", "reward", "planner", "home"]),
                       st.dictionaries(st.sampled_from(["name", "kind", "frame", "vehicle", "duration_s", "piece",
                                                        "thrust_n", "direction_deg", "steering_deg", "speed_mps",
                                                        "max_speed_mps", "sigma_m", "rate_hz", "step_s", "cell_m",
                                                        "waypoints", "spacing_m", "time_unit_s", "delta_max",
                                                        "clip", "lat", "lon", "period_s", "horizon_steps"]),
                                       toml_values, max_size=8), max_size=8),
       st.sampled_from(sorted(LOADERS)))
def test_generated_toml_only_config_errors(tmp_path: Path, doc: dict[str, Any], loader: str) -> None:
    p = tmp_path / "gen.toml"
    p.write_text("\n".join(f"[{t}]\n" + "\n".join(f"{k} = {toml_literal(v)}" for k, v in body.items())
                           for t, body in doc.items()))
    expect_config_error_naming(p, LOADERS[loader])


json_values = st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8),
                           lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner,
                                                                                       max_size=4), max_leaves=10)


def _shipped_plan(tmp: Path) -> dict[str, Any]:
    p = tmp / "base.plan"
    write_plan(p, track_mission(5, 10.0, 5.0, 100.0), ORIGIN)
    return json.loads(p.read_text())


def _replace_at(doc: Any, path: list[int], value: Any) -> Any:
    """Replace the node reached by following ``path`` (indices into children, modulo) with ``value``."""
    if not path or not isinstance(doc, dict | list) or not doc:
        return value
    keys = list(doc) if isinstance(doc, dict) else list(range(len(doc)))
    k = keys[path[0] % len(keys)]
    doc[k] = _replace_at(doc[k], path[1:], value)
    return doc


@FUZZ
@given(st.lists(st.integers(0, 50), max_size=6), json_values)
def test_mutated_plan_only_config_errors(tmp_path: Path, where: list[int], value: Any) -> None:
    doc = _replace_at(_shipped_plan(tmp_path), where, value)
    p = tmp_path / "m.plan"
    p.write_text(json.dumps(doc))
    expect_config_error_naming(p, lambda q: load_mission_file(q, ORIGIN))


@FUZZ
@given(st.integers(0, 10**6), st.lists(st.sampled_from(["col", "line", "header", "text", "bytes"]), min_size=1,
                                        max_size=4), st.text(max_size=12))
def test_mutated_wpl_only_config_errors(tmp_path: Path, seed: int, ops: list[str], junk: str) -> None:
    base = tmp_path / "base.waypoints"
    write_wpl(base, track_mission(5, 10.0, 5.0, 100.0), ORIGIN)
    lines = base.read_text().splitlines()
    rng = np.random.default_rng(seed)
    for op in ops:
        i = int(rng.integers(0, len(lines))) if lines else 0
        if op == "col" and lines:
            cols = lines[i].split("\t")
            cols[int(rng.integers(0, len(cols)))] = junk
            lines[i] = "\t".join(cols)
        elif op == "line" and lines:
            del lines[i]
        elif op == "header":
            lines[0:1] = [junk]
        elif op == "text":
            lines.insert(i, junk)
    data = "\n".join(lines).encode()
    if "bytes" in ops:
        data += bytes(rng.integers(0, 256, size=5, dtype=np.uint8))
    p = tmp_path / "m.waypoints"
    p.write_bytes(data)
    expect_config_error_naming(p, lambda q: load_mission_file(q, ORIGIN))


def test_plan_with_non_object_mission_is_a_config_error(tmp_path: Path) -> None:
    p = tmp_path / "m.plan"
    p.write_text(json.dumps({"fileType": "Plan", "mission": None}))
    with pytest.raises(ConfigError, match=str(p)):
        load_mission_file(p, ORIGIN)


def test_overflowing_action_grid_is_a_config_error(tmp_path: Path) -> None:
    text = (VEHICLES_DIR / "usv.toml").read_text().replace("thrust_n = [0.0, 35.0, 5.0]", "thrust_n = [0.0, 1e300, 1e-300]")
    assert "1e-300" in text
    p = tmp_path / "usv.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=str(p)):
        load_profile(p)
