"""Vehicle profiles and scenarios load into typed objects; invalid files name file, key and value."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from tvpomdp_hil.errors import ConfigError
from tvpomdp_hil.profiles import load_profile
from tvpomdp_hil.scenarios import load_scenario

USV_TOML = (Path(__file__).resolve().parent.parent / "vehicles" / "usv.toml").read_text()


def test_usv_has_the_papers_action_grid() -> None:
    p = load_profile("usv")
    thrusts = sorted({a.thrust_n for a in p.actions})
    dirs = sorted({round(math.degrees(a.course_offset_rad)) for a in p.actions})
    assert thrusts == [0, 5, 10, 15, 20, 25, 30, 35]
    assert dirs == list(range(-90, 91, 10))
    assert len(p.actions) == 8 * 19
    assert p.mav_type == 11 and p.gps.sigma_m == 1.5
    assert math.isclose(math.degrees(p.disturbance.sigma_rad), 10) and math.isclose(math.degrees(p.disturbance.clip_rad), 10)
    assert max(a.speed_mps for a in p.actions) == pytest.approx(2.5)


def test_turtlebot_has_the_papers_values() -> None:
    p = load_profile("turtlebot")
    assert p.mav_type == 10
    assert {a.speed_mps for a in p.actions} == {0.22}
    assert [round(math.degrees(a.course_offset_rad)) for a in p.actions] == list(range(-30, 31, 5))
    assert (p.reward.safe_step, p.reward.unsafe_step, p.reward.goal) == (-1, -10, 5)
    assert math.isclose(math.degrees(p.disturbance.sigma_rad), 5)


@pytest.mark.parametrize(
    ("old", "new", "fragment"),
    [
        ('sigma_m = 1.5', 'sigma_m = "big"', "gps.sigma_m: expected a number"),
        ('kind = "usv"', 'kind = "plane"', "vehicle.kind: must be one of"),
        ("thrust_n = [0.0, 35.0, 5.0]", "thrust_n = [0.0, 35.0, 0.0]", "actions.thrust_n: step must be > 0"),
        ("discount = 0.95", "discount = 1.5", "planner.discount: must be <= 1.0"),
        ("step_s = 10.0", "step_s = -1.0", "decision.step_s"),
        ("[gps]", "[gpss]", "gpss: unknown key"),
    ],
)
def test_invalid_profile_names_file_key_value(tmp_path: Path, old: str, new: str, fragment: str) -> None:
    f = tmp_path / "bad.toml"
    assert old in USV_TOML
    f.write_text(USV_TOML.replace(old, new, 1))
    with pytest.raises(ConfigError) as e:
        load_profile(f)
    assert fragment in str(e.value) and "bad.toml" in str(e.value)


def test_broken_toml_and_missing_file_are_config_errors(tmp_path: Path) -> None:
    f = tmp_path / "broken.toml"
    f.write_text("[vehicle\nname = ")
    with pytest.raises(ConfigError, match="broken.toml: invalid TOML"):
        load_profile(f)
    with pytest.raises(ConfigError, match="file not found"):
        load_profile(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="unknown vehicle 'submarine'"):
        load_profile("submarine")


def test_scenarios_load_with_missions() -> None:
    usv = load_scenario("usv-s2")
    assert usv.vehicle == "usv" and usv.mission.waypoints.shape == (151, 2)
    rover = load_scenario("rover-s3")
    assert rover.mission.kind == "corridor"
    assert rover.mission.in_safe(rover.mission.waypoints).all()
    assert not rover.mission.in_safe([[150.0, 100.0]])[0]
    with pytest.raises(ConfigError, match="unknown scenario"):
        load_scenario("usv-s9")
