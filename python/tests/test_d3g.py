"""The d3g Python package against the Rust results and independent references."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import d3g

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def lq():
    return d3g.Scenario.load("lq-formation")


def test_scenario_attributes(lq):
    assert lq.name == "lq-formation"
    assert lq.robots == 4 and lq.horizon == 50 and lq.dt == pytest.approx(0.1)
    assert lq.origin == "builtin:lq-formation"
    params = lq.parameters()
    learnable = [p for p in params if p["learnable"]]
    assert {p["name"] for p in learnable} == {
        "goal.weight",
        "goal.terminal_weight",
        "formation.weight",
    }
    assert len(learnable) == 12
    assert all(set(p) >= {"robot", "name", "value", "learnable", "bounds"} for p in params)
    again = d3g.Scenario.from_toml(lq.to_toml())
    assert again.parameters() == params
    assert "lq-formation" in d3g.builtins()


def test_lq_equilibrium_equals_numpy_solve_of_the_kkt_system(lq):
    sol = lq.solve()
    assert sol.status == "converged" and sol.converged
    assert sol.states.shape == (4, 51, 4) and sol.controls.shape == (4, 50, 2)
    # The LQ game's KKT residual is affine in z: K(z) = K(z0) + A (z - z0), so the
    # equilibrium is z0 - A^-1 K(z0), one dense numpy solve independent of the library's
    # sparse Newton iteration.
    rows, cols, vals, res, z0 = lq.kkt()
    n = z0.size
    a = np.zeros((n, n))
    np.add.at(a, (rows, cols), vals)
    z_ref = z0 - np.linalg.solve(a, res)
    assert np.max(np.abs(sol.z - z_ref)) <= 1e-8 * max(1.0, np.max(np.abs(z_ref)))
    # And the residual at the numpy solution is zero.
    assert np.max(np.abs(lq.kkt(z_ref)[3])) < 1e-9
    # x^0 is the scenario's, x^1..x^T come from z.
    np.testing.assert_array_equal(sol.states[:, 0, :], lq.initial_states)
    assert set(sol.traffic) >= {"messages", "bytes"}


def test_distributed_solver_agrees(lq):
    a = lq.solve()
    b = lq.solve(solver="best-response")
    assert b.status == "converged" and b.solver == "best-response"
    np.testing.assert_allclose(b.states, a.states, atol=1e-5)


def test_learn_recovers_parameters_from_noise_free_demonstrations(lq):
    demos = lq.demonstrations(count=3, noise=0.0, seed=1)
    seen = []
    res = d3g.learn(lq, demos, callback=lambda rec: seen.append(rec["total"]))
    assert res.status in ("max_iterations", "loss_tolerance", "parameter_change")
    assert res.converged
    assert len(seen) == len(res.history) and seen[0] > 1e3 * seen[-1]
    for p in res.parameters:
        if p["learnable"]:
            assert p["value"] == pytest.approx(p["true"], rel=1e-3), p
    assert res.record["max_relative_error"] < 1e-3
    # The learned scenario carries the learned values, in its TOML text too.
    back = d3g.Scenario.from_toml(res.learned.to_toml())
    learned = [p["value"] for p in res.parameters]
    assert [p["value"] for p in back.parameters()] == pytest.approx(learned, rel=1e-12)
    states, controls = res.fit()
    np.testing.assert_allclose(states, demos.states[0], atol=1e-3)


def test_callback_false_stops(lq):
    demos = lq.demonstrations(count=1)
    res = d3g.learn(lq, demos, iters=50, callback=lambda rec: rec["iter"] < 2)
    assert res.status == "interrupted" and len(res.history) == 3


def test_learn_from_states_only(lq):
    demos = lq.demonstrations(count=2, seed=3)
    states_only = d3g.Demonstrations(demos.states)
    assert states_only.controls is None
    res = d3g.learn(lq, states_only)
    for p in res.parameters:
        if p["learnable"]:
            assert p["value"] == pytest.approx(p["true"], rel=1e-2), p


def test_user_arrays_and_initial_states(lq):
    demos = lq.demonstrations(count=2, noise=0.01, seed=2)
    x, u = demos.states, demos.controls
    assert x.shape == (2, 4, 51, 4) and u.shape == (2, 4, 50, 2)
    again = d3g.Demonstrations(x[:, :, 1:], u, initial_states=x[:, :, 0])
    np.testing.assert_array_equal(again.states, x)
    np.testing.assert_array_equal(again.initial_states, x[:, :, 0])
    lists = d3g.Demonstrations([x[:, i] for i in range(4)], [u[:, i] for i in range(4)])
    np.testing.assert_array_equal(lists.states, x)
    assert len(lists) == 2


@pytest.mark.parametrize("ext", ["csv", "json", "npy", "npz"])
def test_arrays_round_trip_through_every_format(lq, tmp_path, ext):
    demos = lq.demonstrations(count=2, noise=0.01, seed=4)
    path = tmp_path / f"demos.{ext}"
    demos.save(path)
    back = d3g.Demonstrations.load(path, lq)
    tol = 1e-15 if ext == "json" else 0.0
    np.testing.assert_allclose(back.states, demos.states, rtol=tol, atol=tol)
    np.testing.assert_allclose(back.controls, demos.controls, rtol=tol, atol=tol)
    # User arrays too.
    mine = d3g.Demonstrations(demos.states, demos.controls)
    mine.save(tmp_path / f"mine.{ext}", lq)
    np.testing.assert_allclose(
        d3g.Demonstrations.load(tmp_path / f"mine.{ext}", lq).states, demos.states, rtol=tol
    )


def test_bad_shapes_raise_value_errors_naming_the_array(lq):
    with pytest.raises(ValueError, match=r"`states` has 2 axes"):
        d3g.Demonstrations(np.zeros((2, 3)))
    x = np.zeros((2, 4, 51, 4))
    with pytest.raises(ValueError, match=r"`controls` for robot 0: axis 1 \(T steps\) is 49, expected 50"):
        d3g.Demonstrations(x, np.zeros((2, 4, 49, 2)))
    with pytest.raises(ValueError, match=r"`controls` for robot 0: axis 0 \(demonstrations\) is 3"):
        d3g.Demonstrations(x, np.zeros((3, 4, 50, 2)))
    three = d3g.Demonstrations(np.zeros((2, 3, 51, 4)), np.zeros((2, 3, 50, 2)))
    with pytest.raises(ValueError, match="demonstration 0: has 3 robots, the scenario has 4"):
        d3g.learn(lq, three)
    short = d3g.Demonstrations(np.zeros((1, 4, 41, 4)), np.zeros((1, 4, 40, 2)))
    with pytest.raises(ValueError, match=r"robot 0 has 41 time steps, expected 51"):
        d3g.learn(lq, short)
    with pytest.raises(ValueError, match="not a numeric array"):
        d3g.Demonstrations("abc")
    with pytest.raises(ValueError):
        lq.solve(solver="magic")
    with pytest.raises(ValueError):
        d3g.learn(lq, lq.demonstrations(count=1), optimizer="magic")


def test_bad_toml_and_files_raise_the_library_messages(tmp_path, lq):
    with pytest.raises(d3g.ScenarioError, match="<text>"):
        d3g.Scenario.from_toml("horizon = ")
    bad = lq.to_toml().replace("horizon = 50", "horizon = -3")
    with pytest.raises(d3g.ScenarioError, match="horizon"):
        d3g.Scenario.from_toml(bad, "bad.toml")
    with pytest.raises(d3g.ScenarioError, match="unknown scenario `nope`"):
        d3g.Scenario.load("nope")
    with pytest.raises(d3g.ScenarioError, match="cannot read scenario file"):
        d3g.Scenario.load(str(tmp_path / "missing.toml"))
    p = tmp_path / "s.toml"
    p.write_text(lq.to_toml())
    assert d3g.Scenario.load(str(p)).origin == str(p)
    with pytest.raises(d3g.FormatError, match="unknown demonstration file type"):
        lq.demonstrations(count=1).save(tmp_path / "d.txt")
    with pytest.raises(d3g.FormatError, match="cannot read demonstration file"):
        d3g.Demonstrations.load(tmp_path / "none.csv", lq)
    (tmp_path / "bad.csv").write_text("demo,robot,t,px\n0,0,0,abc\n")
    with pytest.raises(d3g.FormatError, match="bad.csv: line 1"):
        d3g.Demonstrations.load(tmp_path / "bad.csv", lq)


def test_run_matches_learn_and_writes_files_only_with_out(lq, tmp_path):
    report = d3g.run("lq-formation", iters=20)
    assert report["scenario"] == "lq-formation" and report["files"] == []
    gen = report["learning"]["demos"]["generated"]
    demos = lq.demonstrations(
        count=gen["count"], noise=gen["noise"], seed=gen["seed"], perturbation=gen["perturbation"]
    )
    res = d3g.learn(lq, demos, iters=20)
    mine = [p["value"] for p in res.parameters if p["learnable"]]
    theirs = [p["learned"] for p in report["learning"]["parameters"]]
    assert mine == pytest.approx(theirs, rel=1e-12)
    out = tmp_path / "run"
    report = d3g.run("lq-formation", out=str(out), iters=5)
    for f in report["files"]:
        assert (out / f).is_file(), f
    assert d3g.Demonstrations.load(out / "demos.csv", lq).states.shape == (3, 4, 51, 4)


def test_ctrl_c_stops_a_long_learn(tmp_path):
    script = textwrap.dedent(
        """
        import sys, d3g
        sc = d3g.Scenario.load("lq-formation")
        demos = sc.demonstrations(count=3)
        def started(rec):
            if rec["iter"] == 1:
                print("started", flush=True)
        try:
            d3g.learn(sc, demos, optimizer="gd", lr=1e-6, iters=1000000, callback=started)
        except KeyboardInterrupt:
            print("interrupted", flush=True)
            sys.exit(0)
        sys.exit(3)
        """
    )
    child = subprocess.Popen(
        [sys.executable, "-c", script], stdout=subprocess.PIPE, text=True
    )
    try:
        assert child.stdout.readline().strip() == "started"
        time.sleep(0.5)
        t0 = time.monotonic()
        child.send_signal(signal.SIGINT)
        out, _ = child.communicate(timeout=10)
        elapsed = time.monotonic() - t0
    finally:
        child.kill()
    assert child.returncode == 0 and "interrupted" in out
    assert elapsed < 1.0, f"KeyboardInterrupt after {elapsed:.2f} s"


def test_quickstart_example_runs(tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg", D3G_OUT=str(tmp_path))
    done = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "python" / "quickstart.py")],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr
    assert "learned" in done.stdout
