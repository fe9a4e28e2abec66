"""Schedules: each form against its formula, the paper's scenarios, and validation errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tvpomdp_hil.errors import ConfigError
from tvpomdp_hil.scenarios import load_scenario, scenario_names
from tvpomdp_hil.schedules import FORMS, schedule_from_dict


def one_piece(form: str, **params: float) -> dict:
    return {"time_unit_s": 1.0, "clip": [0.0, 1.0], "piece": [{"form": form, "start": 0.0, "end": 20.0, **params}]}


FORMULAS = {
    "constant": ({"value": 0.7}, lambda u: 0.7 + 0 * u),
    "linear": ({"intercept": 1.0, "slope": -0.05}, lambda u: 1 - u / 20),
    "exponential": ({"scale": 0.9, "rate": -0.05}, lambda u: 0.9 * np.exp(-0.05 * u)),
    "sigmoid": ({"center": 5.0, "rate": 1.0}, lambda u: 1 / (1 + np.exp(-(u - 5)))),
    "gaussian": ({"center": 10.0, "width": 1.0}, lambda u: np.exp(-((u - 10) ** 2) / 2)),
    "sinusoid": ({"amplitude": 0.2, "period": 8.0, "offset": 0.5}, lambda u: 0.5 + 0.2 * np.sin(2 * np.pi * u / 8)),
}


def test_every_form_has_a_formula_test() -> None:
    assert set(FORMULAS) == set(FORMS)


@pytest.mark.parametrize("form", sorted(FORMULAS))
def test_form_matches_formula(form: str) -> None:
    params, f = FORMULAS[form]
    sch = schedule_from_dict(one_piece(form, **params))
    u = np.linspace(0.0, 20.0, 201)
    np.testing.assert_allclose(sch.values(u), np.clip(f(u), 0, 1), rtol=0, atol=1e-12)


@given(st.floats(0.1, 100.0), st.floats(0.0, 20.0))
def test_time_unit_stretches(unit: float, u: float) -> None:
    base = schedule_from_dict(one_piece("linear", intercept=1.0, slope=-0.05))
    stretched = base.stretched(20.0 * unit)
    assert math.isclose(stretched(u * unit), base(u), abs_tol=1e-12)


def test_paper_scenarios_match_paper_formulas() -> None:
    paper = {
        "usv-s1": lambda u: 0.7 + 0 * u,
        "usv-s2": lambda u: 1 - u / 20,
        "rover-s1": lambda u: 0.9 + 0 * u,
        "rover-s2": lambda u: 0.9 * np.exp(-0.05 * u),
        "rover-s3": lambda u: np.where(u < 10, 1 / (1 + np.exp(-(u - 5))), np.exp(-((u - 10) ** 2) / 2)),
    }
    assert set(paper) <= set(scenario_names())
    for name, f in paper.items():
        sc = load_scenario(name)
        u = np.linspace(0, 20, 81)
        np.testing.assert_allclose(sc.schedule.values(u * sc.schedule.time_unit_s), f(u), atol=1e-12)


def test_time_varying_scenarios_respect_delta_max_except_the_abrupt_one() -> None:
    for name in ("usv-s2", "rover-s2"):
        sc = load_scenario(name)
        assert sc.schedule.max_step_change(sc.disturbance_period_s) <= sc.schedule.delta_max + 1e-9
    s3 = load_scenario("rover-s3")
    assert s3.schedule.max_step_change(s3.disturbance_period_s) > s3.schedule.delta_max


def test_outside_the_pieces_holds_the_end_values() -> None:
    sch = schedule_from_dict(one_piece("linear", intercept=1.0, slope=-0.05))
    assert sch(-5.0) == 1.0 and sch(100.0) == 0.0


@pytest.mark.parametrize(
    ("table", "fragment"),
    [
        ({"piece": []}, "at least one"),
        ({"piece": [{"form": "cubic", "start": 0, "end": 1}]}, "schedule.piece[0].form"),
        ({"piece": [{"form": "constant", "start": 0, "end": 1}]}, "schedule.piece[0].value: required"),
        ({"piece": [{"form": "constant", "start": 1, "end": 0, "value": 1}]}, "schedule.piece[0].end"),
        ({"piece": [{"form": "constant", "start": 0, "end": 1, "value": "x"}]}, "expected a number"),
        ({"piece": [{"form": "constant", "start": 0, "end": 1, "value": 1, "vlaue": 2}]}, "vlaue: unknown key"),
        (
            {"piece": [{"form": "constant", "start": 0, "end": 1, "value": 1}, {"form": "constant", "start": 2, "end": 3, "value": 1}]},
            "schedule.piece[1].start",
        ),
        ({"time_unit_s": 0, "piece": [{"form": "constant", "start": 0, "end": 1, "value": 1}]}, "time_unit_s"),
        ({"delta_max": -1, "piece": [{"form": "constant", "start": 0, "end": 1, "value": 1}]}, "delta_max"),
    ],
)
def test_invalid_schedules_name_the_key(table: dict, fragment: str) -> None:
    with pytest.raises(ConfigError) as e:
        schedule_from_dict(table, source="s.toml")
    assert fragment in str(e.value)
    assert "s.toml" in str(e.value)
