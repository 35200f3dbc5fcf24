#!/usr/bin/env python3
"""Reruns the non-ok cases of the bad-input probe (issue 12) against a d3g binary and
prints one Markdown table row per case: case, exit code, the first lines of stderr.

    python3 scripts/probe-rerun.py [path/to/d3g] > /tmp/probe.md

Every case builds its own input from the built-in scenarios in scenarios/ (in a scratch
folder) and runs with a timeout (a timed-out case shows exit `timeout` and what it had
printed). The signal, kill and concurrency cases are tests, not rows here:
crates/d3g-cli/tests/reliability.rs and crates/d3g-cli/src/outdir.rs.
"""

import os
import re
import shutil
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
D3G = os.path.abspath(sys.argv[1]) if len(sys.argv) > 1 else os.path.join(ROOT, "target/release/d3g")
WORK = tempfile.mkdtemp(prefix="d3g-probe-")


def builtin(name):
    with open(os.path.join(ROOT, "scenarios", name + ".toml")) as f:
        return f.read()


def put(name, text):
    path = os.path.join(WORK, name)
    mode = "wb" if isinstance(text, bytes) else "w"
    with open(path, mode) as f:
        f.write(text)
    return name


def robots_block(text):
    i = text.index("[[robots]]")
    j = text.index("[learning]")
    return text[:i], text[i:j], text[j:]


def many(n, graph):
    head, _, tail = robots_block(builtin("lq-formation"))
    head = head.replace('kind = "path"', f'kind = "{graph}"')
    rows = "".join(
        f"[[robots]]\nmodel = \"double_integrator\"\nx0 = [{i * 1.0}, 0.0, 0.0, 0.0]\n"
        f"goal = [{i * 1.0}, 4.0]\nslot = [{i * 0.8}, 0.0]\n\n"
        for i in range(n)
    )
    return head + rows + tail


def with_collision(text):
    return text.replace("[learning]", '[[objective]]\nterm = "collision"\nweight = 1.0\nradius = 0.5\n\n[learning]', 1)


def run(args, timeout=120, env=None):
    e = dict(os.environ)
    e.update(env or {})
    try:
        p = subprocess.run([D3G] + args, cwd=WORK, capture_output=True, timeout=timeout, env=e)
        code, err, out = str(p.returncode), p.stderr, p.stdout
    except subprocess.TimeoutExpired as t:
        code, err, out = f"timeout {timeout} s", t.stderr or b"", t.stdout or b""
    err = err.decode("utf-8", "replace")
    out = out.decode("utf-8", "replace")
    return code, err, out


def cell(text, limit=400):
    text = " / ".join(l.strip() for l in text.splitlines() if l.strip() and not l.startswith("learning: iteration"))
    text = text.replace("|", "\\|")
    return text if len(text) <= limit else text[:limit] + " …"


CASES = []


def case(name):
    def wrap(f):
        CASES.append((name, f))
        return f
    return wrap


lq = builtin("lq-formation")


@case("sc_h_1e9")
def _():
    return run(["solve", put("h1e9.toml", lq.replace("horizon = 50", "horizon = 1000000000")), "--out", "o"])


@case("sc_h_u64max")
def _():
    return run(["solve", put("hmax.toml", lq.replace("horizon = 50", "horizon = 9223372036854775807")), "--out", "o"])


@case("sc_huge_1e308 (x0 = 1e308)")
def _():
    return run(["solve", put("x308.toml", lq.replace("x0 = [1.0, 0.0, 0.0, 0.0]", "x0 = [1e308, 0.0, 0.0, 0.0]")), "--out", "o"])


@case("sc_many_1000_complete")
def _():
    return run(["solve", put("c1000.toml", many(1000, "complete")), "--out", "o"], timeout=60)


@case("sc_many_5000_star")
def _():
    return run(["solve", put("s5000.toml", many(5000, "star")), "--out", "o"], timeout=30)


@case("sc_r0_empty_list (top level)")
def _():
    head, _, tail = robots_block(lq)
    return run(["solve", put("r0.toml", head.replace("horizon = 50", "robots = []\nhorizon = 50") + tail), "--out", "o"])


@case("sc_r0_empty_list (below [[objective]])")
def _():
    head, _, tail = robots_block(lq)
    return run(["solve", put("r0b.toml", head + "robots = []\n\n" + tail), "--out", "o"])


@case("sc_same_pos_collision")
def _():
    t = with_collision(lq.replace("x0 = [1.0, 0.0, 0.0, 0.0]", "x0 = [0.0, 0.0, 0.0, 0.0]"))
    return run(["solve", put("same.toml", t), "--out", "o"])


def fg_robot_at(dx, dy):
    t = builtin("formation-gap")
    # The first robot's x0 onto obstacle 2's centre (+ offset).
    m = re.search(r"x0 = \[([^\]]*)\]", t)
    parts = [p.strip() for p in m.group(1).split(",")]
    parts[0], parts[1] = str(0.0 + dx), str(-1.8 + dy)
    return t[: m.start()] + "x0 = [" + ", ".join(parts) + "]" + t[m.end():]


@case("sc_start_in_obstacle")
def _():
    return run(["solve", put("inobs.toml", fg_robot_at(0.0, 0.01)), "--out", "o"])


@case("sc_start_on_obst_rim")
def _():
    return run(["solve", put("rim.toml", fg_robot_at(0.15, 0.0)), "--out", "o"])


@case("sc_unk_term_key (terminal_weight on control)")
def _():
    t = lq.replace('term = "control"\nweight = 0.1', 'term = "control"\nweight = 0.1\nterminal_weight = 1.0')
    return run(["solve", put("ctw.toml", t), "--out", "o"])


@case("sc_x0_v_huge (vx = 1e300)")
def _():
    return run(["solve", put("v300.toml", lq.replace("x0 = [1.0, 0.0, 0.0, 0.0]", "x0 = [1.0, 0.0, 1e300, 0.0]")), "--out", "o"])


def demos(fmt="csv"):
    name = f"demos.{fmt}"
    if not os.path.exists(os.path.join(WORK, name)):
        run(["demo", "-o", name])
    return name


@case("dm_garbage.csv")
def _():
    junk = b"\x00\x01" + bytes(range(32, 127)) * 30 + b"\n1,2,3\n"
    return run(["learn", "--demos", put("garbage.csv", junk), "--iters", "1", "-o", "o"])


@case("dm_garbage_utf8.csv")
def _():
    junk = ("\u0001ÄÖÜ€" * 300 + "\n1,2,3\n").encode()
    return run(["learn", "--demos", put("garbage8.csv", junk), "--iters", "1", "-o", "o"])


@case("dm_huge_cell.csv")
def _():
    lines = open(os.path.join(WORK, demos())).read().splitlines()
    cells = lines[2].split(",")
    cells[3] = "1e308"
    lines[2] = ",".join(cells)
    return run(["learn", "--demos", put("huge.csv", "\n".join(lines) + "\n"), "--iters", "2", "-o", "o"])


@case("dm_json_hdr_dt.json")
def _():
    import json
    v = json.load(open(os.path.join(WORK, demos("json"))))
    v["dt"] = 0.5
    return run(["learn", "--demos", put("dt.json", json.dumps(v)), "--iters", "1", "-o", "o"])


@case("dm_wrong_robots.csv (T=50/4 robots vs T=20/2)")
def _():
    head, block, tail = robots_block(lq)
    two = block.split("[[robots]]")[1:3]
    small = head.replace("horizon = 50", "horizon = 20") + "".join("[[robots]]" + b for b in two) + tail
    return run(["learn", put("small.toml", small), "--demos", demos(), "--iters", "1", "-o", "o"])


@case("demo_count_huge")
def _():
    return run(["demo", "--count", "100000000", "-o", "big.csv"], timeout=60)


@case("demo_noise_neg")
def _():
    return run(["demo", "--noise", "-1", "-o", "n.csv"])


@case("demo_seed_neg")
def _():
    return run(["demo", "--seed", "-1", "-o", "n.csv"])


@case("demo_pert_1e6")
def _():
    return run(["demo", "--perturbation", "1e6", "-o", "p.csv"])


@case("learn_out_is_file")
def _():
    put("afile", "x")
    return run(["learn", "--demos", demos(), "--iters", "1", "-o", "afile"])


@case("learn_out_under_file")
def _():
    put("afile", "x")
    return run(["learn", "--demos", demos(), "--iters", "1", "-o", "afile/sub"])


@case("ln_lr_1e300 (gd, full)")
def _():
    return run(["learn", "--demos", demos(), "--optimizer", "gd", "--grad", "full", "--lr", "1e300", "--iters", "3", "-o", "o"])


@case("ln_gp_uc (--solver gradient-play, 1 iteration)")
def _():
    run(["demo", "unicycle-crossing", "-o", "uc.csv"])
    return run(["learn", "unicycle-crossing", "--demos", "uc.csv", "--solver", "gradient-play", "--iters", "1", "-o", "o"], timeout=300)


@case("ln_nf_lq (--backward network-flow, 1 iteration)")
def _():
    return run(["learn", "--demos", demos(), "--backward", "network-flow", "--iters", "1", "-o", "o"], timeout=300)


@case("ln_nolearn")
def _():
    t = lq.replace("learn = true\n", "")
    return run(["learn", put("nolearn.toml", t), "--demos", demos(), "--iters", "1", "-o", "o"])


@case("ln_p_init_1e6_3 (init weights 1e6, 3 iterations)")
def _():
    t = lq.replace("init = { weight = 0.5, terminal_weight = 15.0 }", "init = { weight = 1e6, terminal_weight = 1e6 }").replace("init = 1.5", "init = 1e6")
    return run(["learn", put("init1e6.toml", t), "--demos", demos(), "--iters", "3", "-o", "o"], timeout=120)


@case("rn_p_weight_1e12 (goal weight 1e12)")
def _():
    t = lq.replace("weight = 1.0\nterminal_weight = 10.0", "weight = 1e12\nterminal_weight = 1e13", 1)
    return run(["solve", put("w12.toml", t), "--out", "o"])


@case("rn_nolearn")
def _():
    return run(["run", put("nolearn.toml", lq.replace("learn = true\n", "")), "--iters", "1", "-o", "o"])


@case("rn_warn_stream (learn --iters 0 on swap)")
def _():
    code, err, out = run(["learn", "--demos", demos(), "--iters", "0", "--backward", "block-jacobi", "--max-rounds", "1", "-o", "o"])
    return code, "stderr: " + err, "stdout has warning: " + str("warning" in out)


@case("bench --budget -1")
def _():
    return run(["bench", "--budget", "-1"])


@case("sv_br_collide (best-response, robots at one point)")
def _():
    t = with_collision(lq.replace("x0 = [1.0, 0.0, 0.0, 0.0]", "x0 = [0.0, 0.0, 0.0, 0.0]"))
    return run(["solve", put("same.toml", t), "--solver", "best-response", "--out", "o"])


@case("sv_gp_uc (gradient-play on unicycle-crossing)")
def _():
    return run(["solve", "unicycle-crossing", "--solver", "gradient-play", "--out", "o"], timeout=300)


@case("opt_sweep_newton")
def _():
    return run(["solve", "--sweep", "colored", "--out", "o"])


@case("out_mixed (solve over another scenario's files, a plot that cannot be written)")
def _():
    run(["solve", "lq-formation", "--out", "mixed"])
    before = {f: open(os.path.join(WORK, "mixed", f), "rb").read() for f in ("trajectory.csv", "solution.json", "trajectories.svg")}
    os.remove(os.path.join(WORK, "mixed", "trajectories.png"))
    os.mkdir(os.path.join(WORK, "mixed", "trajectories.png"))
    code, err, out = run(["solve", "swap", "--out", "mixed"])
    same = all(open(os.path.join(WORK, "mixed", f), "rb").read() == b for f, b in before.items())
    return code, err + f"\nearlier csv, json, svg unchanged: {same}", out


@case("run_all_out_file")
def _():
    put("afile", "x")
    return run(["run", "all", "-o", "afile"])


@case("name_abs / name_dotdot / name_newline (default out dir)")
def _():
    res = []
    for n, v in [("abs", "/tmp/ABS_ESCAPE"), ("dotdot", "../../escape"), ("nl", "a\\nb/c")]:
        run(["solve", put(f"name_{n}.toml", lq.replace('name = "lq-formation"', f'name = "{v}"'))])
    return "0", "written under out/: " + ", ".join(sorted(os.listdir(os.path.join(WORK, "out")))), ""


@case("run swap --seed 99")
def _():
    return run(["run", "swap", "--seed", "99", "--iters", "1", "-o", "o"], timeout=300)


def main():
    print("| case | exit | stderr (first lines) |")
    print("|---|---|---|")
    only = os.environ.get("ONLY")
    for name, f in CASES:
        if only and only not in name:
            continue
        code, err, _out = f()
        print(f"| {name} | {code} | {cell(err)} |", flush=True)
    shutil.rmtree(WORK, ignore_errors=True)


if __name__ == "__main__":
    main()
