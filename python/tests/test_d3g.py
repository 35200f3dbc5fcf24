"""The d3g Python package against the Rust results and independent references."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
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
    # A parameter_change stop appends one record at the returned parameters that the
    # callback does not see (as in the Rust learner's observer).
    extra = 1 if res.status == "parameter_change" else 0
    assert len(seen) + extra == len(res.history) and seen[0] > 1e3 * seen[-1]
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


def test_an_exception_in_the_callback_is_raised_and_stops_learning(lq):
    demos = lq.demonstrations(count=1)
    seen = []

    def bad(rec):
        seen.append(rec["iter"])
        if rec["iter"] == 1:
            raise ZeroDivisionError("from the callback")

    with pytest.raises(ZeroDivisionError, match="from the callback"):
        d3g.learn(lq, demos, iters=50, callback=bad)
    assert seen == [0, 1]
    # The stop it requested is withdrawn: the next solve runs to the end.
    assert lq.solve().status == "converged"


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


@pytest.mark.parametrize("ext", ["json", "npy", "npz"])
def test_load_without_a_scenario(lq, tmp_path, ext):
    demos = lq.demonstrations(count=2, noise=0.01, seed=4)
    path = tmp_path / f"demos.{ext}"
    demos.save(path)
    back = d3g.Demonstrations.load(path)
    tol = 1e-15 if ext == "json" else 0.0
    np.testing.assert_allclose(back.states, demos.states, rtol=tol, atol=tol)
    np.testing.assert_allclose(back.controls, demos.controls, rtol=tol, atol=tol)
    res = d3g.learn(lq, back, iters=1)
    assert res.record["demos"]["file"] == str(path)
    if ext == "json":
        # JSON names the robots' models: the demonstrations can be written again.
        back.save(tmp_path / "again.csv")
        np.testing.assert_array_equal(
            d3g.Demonstrations.load(tmp_path / "again.csv", lq).states, back.states
        )
    else:
        with pytest.raises(ValueError, match="save needs the scenario"):
            back.save(tmp_path / "again.csv")


def mixed_dimensions(lq):
    """lq-formation with robot 3 a planar quadrotor (6 states, 2 other controls)."""
    old = 'model = "double_integrator"\nx0 = [3.0, 0.0, 0.0, 0.0]'
    new = 'model = "planar_quadrotor"\nx0 = [3.0, 0.0, 0.0, 0.0, 0.0, 0.0]'
    text = lq.to_toml()
    assert text.count(old) == 1
    return d3g.Scenario.from_toml(text.replace(old, new), "mixed")


def test_load_without_a_scenario_robots_of_different_dimensions(lq, tmp_path):
    sc = mixed_dimensions(lq)
    demos = sc.demonstrations(count=2, seed=2)
    assert [a.shape for a in demos.states] == [(2, 51, 4)] * 3 + [(2, 51, 6)]
    for ext in ("json", "npz"):
        demos.save(tmp_path / f"d.{ext}")
        back = d3g.Demonstrations.load(tmp_path / f"d.{ext}")
        tol = 1e-15 if ext == "json" else 0.0
        assert isinstance(back.states, list) and len(back.states) == 4
        for a, b in zip(back.states, demos.states):
            np.testing.assert_allclose(a, b, rtol=tol, atol=tol)
        # (Every robot has 2 controls: those stack.)
        np.testing.assert_allclose(back.controls, demos.controls, rtol=tol, atol=tol)
        d3g.learn(sc, back, iters=1)  # fits the scenario's game


def test_load_without_a_scenario_says_what_is_missing(lq, tmp_path):
    demos = lq.demonstrations(count=1)
    demos.save(tmp_path / "d.csv")
    with pytest.raises(ValueError, match=r"d\.csv.*does not say which model.*scenario="):
        d3g.Demonstrations.load(tmp_path / "d.csv")
    (tmp_path / "bare.json").write_text('{"demos": []}')
    with pytest.raises(ValueError, match=r"does not give the horizon \(key `horizon`\).*scenario="):
        d3g.Demonstrations.load(tmp_path / "bare.json")
    (tmp_path / "odd.json").write_text('{"horizon": 3, "robots": [{"model": "hovercraft"}]}')
    with pytest.raises(ValueError, match="`hovercraft`, which is not a built-in model"):
        d3g.Demonstrations.load(tmp_path / "odd.json")
    # Files that are not what their names say: the library reader's messages.
    (tmp_path / "junk.npy").write_bytes(b"garbage")
    with pytest.raises(d3g.FormatError, match="junk.npy: not a NumPy .npy file"):
        d3g.Demonstrations.load(tmp_path / "junk.npy")
    np.save(tmp_path / "flat.npy", np.zeros((2, 3)))
    with pytest.raises(d3g.FormatError, match=r"flat.npy: array `demos` has 2 axes"):
        d3g.Demonstrations.load(tmp_path / "flat.npy")
    full = np.zeros((1, 4, 51, 6))
    np.save(tmp_path / "full.npy", full)
    with pytest.raises(ValueError, match="no NaN controls at the last step"):
        d3g.Demonstrations.load(tmp_path / "full.npy")
    with pytest.raises(d3g.FormatError, match="cannot read demonstration file"):
        d3g.Demonstrations.load(tmp_path / "none.json")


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


def test_learn_defaults_are_explicit_and_none_takes_the_scenarios(lq):
    demos = lq.demonstrations(count=1)
    settings = d3g.learn(lq, demos, iters=1).record["settings"]
    assert (settings["grad"], settings["optimizer"], settings["backward"], settings["solver"]) == (
        "local",
        "gauss-newton",
        "direct",
        "newton",
    )
    # None: the scenario's [learning] value (lq-formation leaves them at the library's
    # defaults, now local and gauss-newton too), as `d3g learn` without the flags.
    settings = d3g.learn(lq, demos, iters=1, grad=None, optimizer=None, solver=None).record[
        "settings"
    ]
    assert (settings["grad"], settings["optimizer"], settings["solver"]) == (
        "local",
        "gauss-newton",
        "newton",
    )
    # ... and a scenario that says otherwise is followed.
    settings = d3g.learn(lq, demos, iters=1, grad="full", optimizer="adam").record["settings"]
    assert (settings["grad"], settings["optimizer"]) == ("full", "adam")


def run_demos(sc, report):
    """The demonstrations a d3g.run report learned from, generated again."""
    gen = report["learning"]["demos"]["generated"]
    return sc.demonstrations(
        count=gen["count"], noise=gen["noise"], seed=gen["seed"], perturbation=gen["perturbation"]
    )


def run_options(report):
    """The d3g.learn keywords of the settings a d3g.run report used."""
    s = report["learning"]["settings"]
    return dict(grad=s["grad"], optimizer=s["optimizer"], solver=s["solver"], iters=s["iters"], lr=s["lr"])


def test_run_matches_learn_and_writes_files_only_with_out(lq, tmp_path):
    report = d3g.run("lq-formation", iters=20)
    assert report["scenario"] == "lq-formation" and report["files"] == []
    res = d3g.learn(lq, run_demos(lq, report), **run_options(report))
    mine = [p["value"] for p in res.parameters if p["learnable"]]
    theirs = [p["learned"] for p in report["learning"]["parameters"]]
    assert mine == pytest.approx(theirs, rel=1e-12)
    out = tmp_path / "run"
    report = d3g.run("lq-formation", out=str(out), iters=5)
    assert report["files"] == ["demos.csv", "learned.toml", "history.csv", "learn.json", "report.json"]
    for f in report["files"]:
        assert (out / f).is_file(), f
    assert d3g.Demonstrations.load(out / "demos.csv", lq).states.shape == (3, 4, 51, 4)
    learn_json = json.loads((out / "learn.json").read_text())
    assert learn_json["files"] == report["files"][:4]
    assert learn_json["demos"]["file"] == str(out / "demos.csv")
    assert json.loads((out / "report.json").read_text())["files"] == report["files"]
    history = (out / "history.csv").read_text().splitlines()
    assert history[0].startswith("iter,total,loss_0,loss_1,loss_2,loss_3,r0.goal.weight,")
    assert len(history) == 1 + 6  # the header, iterations 0..5


def test_run_out_never_removes_files_d3g_did_not_write(tmp_path, monkeypatch):
    # out= follows -o's rules: the user's files are never removed or replaced.
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.md").write_text("my notes")
    with pytest.raises(ValueError, match=r"holds files d3g did not write \(`notes.md`\).*force=True"):
        d3g.run("lq-formation", out=str(out), iters=1)
    assert sorted(p.name for p in out.iterdir()) == ["notes.md"]
    d3g.run("lq-formation", out=str(out), iters=1, force=True)
    assert (out / "notes.md").read_text() == "my notes" and (out / "learned.toml").is_file()
    (out / "notes.md").unlink()
    d3g.run("lq-formation", out=str(out), iters=1)  # a folder d3g wrote alone: no force
    # The working directory (or a parent of it) and the scenario's own folder: refused.
    monkeypatch.chdir(out)
    for o in [".", "..", str(tmp_path)]:
        with pytest.raises(ValueError, match="working directory"):
            d3g.run("lq-formation", out=o, iters=1, force=True)
    scen = tmp_path / "sc"
    scen.mkdir()
    (scen / "lq.toml").write_text(d3g.Scenario.load("lq-formation").to_toml())
    with pytest.raises(ValueError, match="holds the scenario file"):
        d3g.run(str(scen / "lq.toml"), out=str(scen), iters=1, force=True)
    assert sorted(p.name for p in scen.iterdir()) == ["lq.toml"]


def test_learned_toml_is_the_libraries(lq, tmp_path):
    # d3g.run(out) writes learned.toml through the library (Learned::learned_toml, as the
    # command line does); LearnResult.learned is the same text for the same run.
    out = tmp_path / "run"
    report = d3g.run("lq-formation", out=str(out), iters=5)
    res = d3g.learn(lq, run_demos(lq, report), **run_options(report))
    text = (out / "learned.toml").read_text()
    assert res.learned.to_toml() == text
    assert text.startswith("# Learned by d3g from 3 demonstration(s) generated from the true parameters")
    assert res.learned.origin == "builtin:lq-formation (learned)"


def cli_binary():
    """The built command-line tool, if there is one."""
    dirs = [os.environ.get("CARGO_TARGET_DIR"), str(ROOT / "target")]
    for d in filter(None, dirs):
        exe = Path(d) / "release" / "d3g"
        if exe.is_file() and os.access(exe, os.X_OK):
            return exe
    return None


@pytest.mark.skipif(cli_binary() is None, reason="no target/release/d3g (cargo build --release -p d3g-cli)")
def test_learned_toml_is_byte_identical_to_the_clis(lq, tmp_path):
    demo_file = tmp_path / "demos.json"
    lq.demonstrations(count=2, noise=0.01, seed=5).save(demo_file)
    out = tmp_path / "cli"
    done = subprocess.run(
        [str(cli_binary()), "learn", "lq-formation", "--demos", str(demo_file), "--iters", "4",
         "--grad", "local", "--optimizer", "gauss-newton", "--out", str(out), "-q"],
        capture_output=True, text=True, timeout=600,
    )
    assert done.returncode == 0, done.stderr
    res = d3g.learn(lq, d3g.Demonstrations.load(demo_file), iters=4)
    assert res.learned.to_toml() == (out / "learned.toml").read_text()
    cli = json.loads((out / "learn.json").read_text())
    assert [p["learned"] for p in cli["parameters"]] == [p["learned"] for p in res.record["parameters"]]
    assert cli["settings"] == res.record["settings"]


def test_ctrl_c_stops_a_long_learn(tmp_path):
    script = textwrap.dedent(
        """
        import signal, sys, d3g
        # A child started from a background job inherits SIGINT ignored: take it back.
        signal.signal(signal.SIGINT, signal.default_int_handler)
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
        out, _ = child.communicate(timeout=60)
        elapsed = time.monotonic() - t0
    finally:
        child.kill()
    assert child.returncode == 0 and "interrupted" in out
    assert elapsed < 1.0, f"KeyboardInterrupt after {elapsed:.2f} s"


def test_ctrl_c_stops_a_long_solve():
    # best-response with an unreachable tolerance and no round limit to speak of would not
    # end (newton may stop at its rounding floor); every robot's agent polls the stop
    # request at each round.
    script = textwrap.dedent(
        """
        import signal, sys, d3g
        # A child started from a background job inherits SIGINT ignored: take it back.
        signal.signal(signal.SIGINT, signal.default_int_handler)
        sc = d3g.Scenario.load("swap")
        print("started", flush=True)
        try:
            sol = sc.solve(solver="best-response", tol=1e-300, max_iters=10**9)
        except KeyboardInterrupt:
            print("interrupted", flush=True)
            sys.exit(0)
        print("finished", sol.status, flush=True)
        sys.exit(3)
        """
    )
    child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "started"
        time.sleep(1.0)
        t0 = time.monotonic()
        child.send_signal(signal.SIGINT)
        line = child.stdout.readline().strip()
        elapsed = time.monotonic() - t0
        child.wait(timeout=30)
    finally:
        child.kill()
    assert line == "interrupted" and child.returncode == 0, line
    assert elapsed < 2.0, f"KeyboardInterrupt {elapsed:.2f} s after SIGINT"


def test_solve_releases_the_gil(lq):
    # A Python thread keeps running while the main thread solves.
    sc = d3g.Scenario.load("unicycle-crossing")
    ticks = []
    stop = threading.Event()

    def tick():
        while not stop.is_set():
            ticks.append(time.monotonic())
            time.sleep(0.01)

    t = threading.Thread(target=tick)
    t.start()
    try:
        t0 = time.monotonic()
        sc.solve()
        t1 = time.monotonic()
    finally:
        stop.set()
        t.join()
    during = [x for x in ticks if t0 < x < t1]
    assert len(during) >= 0.5 * (t1 - t0) / 0.01 * 0.5, (len(during), t1 - t0)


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


def test_tied_parameters_from_the_scenario_move_as_one():
    text = d3g.Scenario.load("lq-formation").to_toml().replace("horizon = 50", "horizon = 20")
    tied = d3g.Scenario.from_toml(text + 'tie = ["goal.weight"]\n')
    demos = tied.demonstrations(count=2, noise=0.0, seed=1)
    res = d3g.learn(tied, demos, iters=5)
    goal = [p["value"] for p in res.parameters if p["name"] == "goal.weight"]
    assert len(goal) == 4 and all(v == goal[0] for v in goal)
    with pytest.raises(d3g.ScenarioError, match="learning.tie"):
        d3g.Scenario.from_toml(text + 'tie = ["goal.wieght"]\n')


TWO_UNICYCLES = textwrap.dedent(
    """
    name = "two-unicycles"
    horizon = 15
    dt = 0.1
    [[objective]]
    term = "goal"
    weight = 1.0
    terminal_weight = 10.0
    learn = true
    init = 1.5
    [[objective]]
    term = "control"
    weight = 0.2
    [[robots]]
    model = "unicycle"
    x0 = [0.0, 0.0, 0.2, 1.0]
    goal = [2.0, 0.3]
    [[robots]]
    model = "unicycle"
    x0 = [2.0, 0.1, 2.9, 1.0]
    goal = [0.0, -0.2]
    """
)


def test_learn_with_an_observation_model_and_unknown_initial_speeds_and_headings():
    sc = d3g.Scenario.from_toml(TWO_UNICYCLES)
    demos = sc.demonstrations(count=2, seed=3)
    observe = {"states": ["px", "py"], "controls": False, "missing": 0.2, "seed": 1}
    res = d3g.learn(sc, demos, iters=10, lr=0.5, observe=observe, unknown_x0=["v", "heading"])
    assert res.converged
    states = res.initial_states
    assert [(s["demo"], s["robot"]) for s in states] == [(0, 0), (0, 1), (1, 0), (1, 1)]
    assert all(s["names"] == ["v", "heading"] for s in states)
    # Noise-free positions: the first robot's speed and heading of the first
    # demonstration (at the scenario's x0) are learned close to the truth.
    assert states[0]["learned"] == pytest.approx([1.0, 0.2], abs=1e-2)
    assert res.record["loss"]["final"] < 1e-3 * res.record["loss"]["initial"]
    # The same model as inline TOML text gives the same result.
    text = '{ states = ["px", "py"], controls = false, missing = 0.2, seed = 1 }'
    again = d3g.learn(sc, demos, iters=10, lr=0.5, observe=text, unknown_x0=["v", "heading"])
    assert again.initial_states == states


def test_bad_observe_and_unknown_x0_keywords_name_the_key(lq):
    demos = lq.demonstrations(count=1)
    with pytest.raises(d3g.ScenarioError, match=r"observe\.states: `speed`"):
        d3g.learn(lq, demos, observe={"states": ["speed"]})
    with pytest.raises(d3g.ScenarioError, match=r"observe\.missing: expected a fraction"):
        d3g.learn(lq, demos, observe={"missing": 1.5})
    with pytest.raises(d3g.ScenarioError, match=r"unknown_x0: `hdg`"):
        d3g.learn(lq, demos, unknown_x0=["hdg"])
    with pytest.raises(ValueError, match=r"observe: observe\.states\[0\]"):
        d3g.learn(lq, demos, observe={"states": [None]})
