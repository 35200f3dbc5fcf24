"""Quickstart: learn four robots' goal and formation weights from demonstrations.

    pip install .            # from the repository root
    python examples/python/quickstart.py

Plots the demonstrations and the learned game's motion if matplotlib is installed
(into $D3G_OUT, default out/python/quickstart.png).
"""

import os

import numpy as np

import d3g

sc = d3g.Scenario.load("lq-formation")
print(sc)

# The equilibrium at the scenario's (true) parameters.
sol = sc.solve()
print(f"solve: {sol.status} in {sol.iterations} iterations, residual {sol.residual:.1e}")

# Demonstrations as numpy arrays: states (D, m, T+1, n), controls (D, m, T, n_u). Real
# data (motion capture, ROS bags) goes in the same way: d3g.Demonstrations(states, controls).
generated = sc.demonstrations(count=3, noise=0.0, seed=1)
demos = d3g.Demonstrations(generated.states, generated.controls)
print(f"demonstrations: states {demos.states.shape}, controls {demos.controls.shape}")


def progress(rec):
    if rec["iter"] % 10 == 0:
        print(f"  iteration {rec['iter']:3d}  loss {rec['total']:.3e}")


res = d3g.learn(sc, demos, callback=progress)
print(res)
print(f"{'robot':>5}  {'parameter':<22} {'true':>8} {'init':>8} {'learned':>10}")
for p in res.parameters:
    if p["learnable"]:
        print(f"{p['robot']:>5}  {p['name']:<22} {p['true']:8.3f} {p['init']:8.3f} {p['value']:10.5f}")

try:
    import matplotlib.pyplot as plt
except ImportError:
    plt = None

if plt is not None:
    states, _ = res.fit()
    fig, ax = plt.subplots(figsize=(6, 5))
    for i in range(sc.robots):
        x = demos.states[0, i]
        ax.plot(x[:, 0], x[:, 1], "o", ms=3, alpha=0.4, label="demonstration" if i == 0 else None)
        ax.plot(states[i, :, 0], states[i, :, 1], "-", label="learned game" if i == 0 else None)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend()
    out = os.environ.get("D3G_OUT", os.path.join("out", "python"))
    os.makedirs(out, exist_ok=True)
    path = os.path.join(out, "quickstart.png")
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")
np.set_printoptions(precision=3)
