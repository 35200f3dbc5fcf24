"""d3g: learn multi-robot coordination as open-loop Nash equilibria of dynamic games.

The Python face of the d3g Rust library (the same computation as the ``d3g`` command-line
tool). Arrays are float64 numpy arrays; shapes are documented on each class.

>>> import d3g
>>> sc = d3g.Scenario.load("lq-formation")
>>> sc.solve().status
'converged'
>>> demos = sc.demonstrations(count=3)
>>> res = d3g.learn(sc, demos)
>>> res.parameters[0]["value"]  # learned value of robot 0's first parameter
"""

from ._d3g import (
    Demonstrations,
    DriveResult,
    FormatError,
    LearnResult,
    Scenario,
    ScenarioError,
    Solution,
    SolverError,
    __version__,
    builtins,
    drive,
    learn,
    run,
)

__all__ = [
    "Demonstrations",
    "DriveResult",
    "FormatError",
    "LearnResult",
    "Scenario",
    "ScenarioError",
    "Solution",
    "SolverError",
    "__version__",
    "builtins",
    "drive",
    "learn",
    "run",
]
