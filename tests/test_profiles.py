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


def test_bundled_profiles_and_scenarios_are_package_data() -> None:
    """They are read from inside the installed package, not from next to a source checkout."""
    import tvpomdp_hil
    from tvpomdp_hil.profiles import VEHICLES_DIR, vehicle_names
    from tvpomdp_hil.scenarios import SCENARIOS_DIR, scenario_names

    package = Path(tvpomdp_hil.__file__).resolve().parent
    for d in (VEHICLES_DIR, SCENARIOS_DIR):
        assert Path(str(d)).resolve().is_relative_to(package)
    assert vehicle_names() == ["turtlebot", "usv"]
    assert scenario_names() == ["rover-s1", "rover-s2", "rover-s3", "usv-s1", "usv-s2"]
    assert Path(load_profile("usv").source).resolve().is_relative_to(package)


def test_names_load_from_any_directory_and_user_paths_still_load(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    mine = tmp_path / "my-boat.toml"
    mine.write_text(USV_TOML.replace('name = "usv"', 'name = "my-boat"'))
    monkeypatch.chdir(tmp_path)
    assert load_profile("usv").name == "usv" and load_scenario("rover-s3").name == "rover-s3"
    assert load_profile("my-boat.toml").name == "my-boat"
    assert load_profile(mine).source == str(mine)
    with pytest.raises(ConfigError, match=r"unknown vehicle '\.\./usv' \(known: turtlebot, usv\)"):
        load_profile("../usv")
    with pytest.raises(ConfigError, match="unknown scenario 'usv-s9'"):
        load_scenario("usv-s9")
