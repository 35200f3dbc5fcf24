"""d3g.drive: the receding-horizon controller against the library's drive tests."""

import json

import numpy as np
import pytest

import d3g


def worst_error(metrics, part=None):
    robots = (metrics[part] if part else metrics)["robots"]
    lost = {l["robot"] for l in metrics["lost"]}
    return max(r["final_goal_error"] for r in robots if r["robot"] not in lost)


def test_without_noise_the_executed_motion_is_the_step0_plan():
    # Open-loop Nash equilibria are time consistent: with the game's own model as the
    # plant and a shrinking horizon, re-planning executes the step-0 plan.
    sc = d3g.Scenario.load("unicycle-crossing")
    r = d3g.drive("unicycle-crossing", substeps=1, park=False)
    xs, us = r.executed
    px, pu = r.plan
    assert xs.shape == (sc.robots, sc.horizon + 1, 4) and us.shape == (sc.robots, sc.horizon, 2)
    assert px.shape == xs.shape and pu.shape == us.shape
    assert np.max(np.abs(xs - px)) < 1e-6
    assert r.open_loop[0].shape == xs.shape
    m = r.metrics
    assert m["steps"] == sc.horizon and m["misses"] == 0
    assert r.warnings == []
    rec = r.records
    n = sc.robots * sc.horizon
    assert rec["robot"].dtype == np.int64 and rec["robot"].shape == (n,)
    assert rec["step"].shape == rec["rounds"].shape == rec["solve_ms"].shape == (n,)
    assert len(rec["status"]) == n and set(rec["status"]) == {"planned"}
    assert "DriveResult(" in repr(r)


def test_replanning_rejects_noise_and_mismatch():
    r = d3g.drive("swap", noise=0.01, mismatch=0.1, horizon=30, seed=4)
    m = r.metrics
    assert m["all_goals_reached"], m["robots"]
    assert m["collisions"] == 0
    closed, open_ = worst_error(m), worst_error(m, "open_loop")
    assert open_ >= 3.0 * closed, (open_, closed)
    # The keys are drive.json's (serde's), nothing added or renamed.
    assert {"steps", "duration", "replanner", "horizon", "robots", "lost", "open_loop"} <= set(m)
    assert m["replanner"] == "best-response" and m["horizon"] == "30"
    json.dumps(m)


def test_a_killed_robot_is_held_and_reported():
    r = d3g.drive("swap", horizon=30, noise=0.01, seed=1, kill=[(2, 20)])
    m = r.metrics
    assert m["lost"] == [{"robot": 2, "step": 20}]
    xs, _ = r.executed
    np.testing.assert_array_equal(xs[2][20], xs[2][-1])
    rec = r.records
    lost = [s for s, i in zip(rec["status"], rec["robot"]) if i == 2 and s == "lost"]
    assert lost
    assert m["all_goals_reached"]


@pytest.mark.parametrize(
    "keywords, named",
    [
        ({"horizon": 0}, "horizon"),
        ({"horizon": "far"}, "horizon"),
        ({"horizon": 10_000}, "horizon"),
        ({"budget_ms": -1}, "budget_ms"),
        ({"budget_ms": 0}, "budget_ms"),
        ({"kill": "x"}, "kill"),
        ({"kill": [(99, 1)]}, "kill"),
        ({"kill": [(0, 100_000)]}, "kill"),
        ({"kill": [(-1, 2)]}, "kill"),
        ({"steps": 0}, "steps"),
        ({"steps": -3}, "steps"),
        ({"replan_every": 0}, "replan_every"),
        ({"substeps": 0}, "substeps"),
        ({"noise": -0.1}, "noise"),
        ({"measurement_noise": float("nan")}, "measurement_noise"),
        ({"mismatch": -1.0}, "mismatch"),
        ({"delay": -1}, "delay"),
        ({"seed": -1}, "seed"),
        ({"goal_tolerance": 0}, "goal_tolerance"),
        ({"max_rounds": 0}, "max_rounds"),
        ({"replanner": "greedy"}, "replanner"),
        ({"sweep": "diagonal"}, "sweep"),
        ({"generalize": True}, "generalize"),
        ({"learned": "/nonexistent/learned.toml"}, "learned"),
    ],
)
def test_bad_values_raise_value_error_naming_the_keyword(keywords, named):
    # unicycle-crossing has no [generalize] scene; every check runs before any driving.
    with pytest.raises(ValueError, match=named):
        d3g.drive("unicycle-crossing", **keywords)


def test_learned_and_generalize_pick_the_game(tmp_path):
    # The scenario's own TOML as the learned game: the same parameters, the same drive.
    sc = d3g.Scenario.load("swap")
    path = tmp_path / "learned.toml"
    path.write_text(sc.to_toml())
    base = d3g.drive(sc, horizon=30, steps=3)
    for learned in (path, str(path), sc):
        r = d3g.drive("swap", horizon=30, steps=3, learned=learned)
        np.testing.assert_array_equal(r.executed[0], base.executed[0])
    with pytest.raises(ValueError, match="learned"):
        d3g.drive("swap", steps=3, learned=d3g.Scenario.load("unicycle-crossing"))
    gen = d3g.drive("swap", horizon=30, steps=2, generalize=True)
    assert gen.metrics["steps"] == 2
