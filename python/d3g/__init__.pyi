"""Type stubs of the d3g extension module (see the docstrings for the details)."""

from os import PathLike
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

__version__: str

Array = npt.NDArray[np.float64]
# Robots of different dimensions come as one array per robot.
Arrays = Union[Array, List[Array]]
ArrayLike = Union[npt.ArrayLike, Sequence[npt.ArrayLike]]
Path = Union[str, "PathLike[str]"]

class ScenarioError(ValueError):
    """A scenario that cannot be loaded; the message names the origin and the key."""

class SolverError(RuntimeError):
    """A solve or learning run that failed (non-convergence is a status, not this)."""

class FormatError(ValueError):
    """A demonstration file that cannot be read or written (names the file and place)."""

def builtins() -> List[str]:
    """The names of the built-in scenarios."""

class Solution:
    """A forward solve: the open-loop Nash equilibrium."""

    @property
    def states(self) -> Arrays:
        """(m, T+1, n): x^0..x^T of every robot (list of (T+1, n_i) if dimensions differ)."""
    @property
    def controls(self) -> Arrays:
        """(m, T, n_u): u^0..u^{T-1} (list of (T, n_u_i) if dimensions differ)."""
    @property
    def status(self) -> str:
        """converged, max_iterations, diverged, singular, stalled or interrupted."""
    @property
    def converged(self) -> bool: ...
    @property
    def solver(self) -> str: ...
    @property
    def iterations(self) -> int: ...
    @property
    def residual(self) -> float:
        """Final max_i ||K_i||_inf."""
    @property
    def costs(self) -> List[float]: ...
    @property
    def seconds(self) -> float: ...
    @property
    def traffic(self) -> Dict[str, int]:
        """messages, bytes, consensus_messages, rounds (distributed solvers)."""
    @property
    def z(self) -> Array:
        """Stacked unknowns (z_1..z_m), z_i = (x^1..x^T, u^0..u^{T-1}, lambda^1..lambda^T)."""

class Scenario:
    """A multi-robot dynamic game with its learning settings."""

    @staticmethod
    def load(name_or_path: str) -> "Scenario":
        """A built-in scenario by name or a TOML file by path (raises ScenarioError)."""
    @staticmethod
    def from_toml(text: str, origin: str = "<text>") -> "Scenario":
        """Parses scenario TOML text (raises ScenarioError)."""
    def to_toml(self) -> str:
        """The scenario's TOML text (a learned scenario's has the learned values)."""
    @property
    def name(self) -> str: ...
    @property
    def description(self) -> str: ...
    @property
    def origin(self) -> str:
        """builtin:NAME, the path, or <text>."""
    @property
    def robots(self) -> int:
        """Number of robots m."""
    @property
    def horizon(self) -> int:
        """Horizon T (steps)."""
    @property
    def dt(self) -> float:
        """Step length (s)."""
    @property
    def state_names(self) -> List[List[str]]: ...
    @property
    def control_names(self) -> List[List[str]]: ...
    @property
    def initial_states(self) -> Arrays:
        """(m, n) (list of (n_i,) if dimensions differ)."""
    def parameters(self) -> List[Dict[str, Any]]:
        """Dicts: robot, name, value, learnable, bounds (lower, upper), init."""
    def solve(
        self, solver: str = "newton", tol: Optional[float] = None, max_iters: Optional[int] = None
    ) -> Solution:
        """The equilibrium from a cold start (newton, best-response, gradient-play).

        Runs with the GIL released; Ctrl-C raises KeyboardInterrupt (a newton solve stops
        within one iteration, the distributed solvers when they return).
        """
    def demonstrations(
        self, count: int = 3, noise: float = 0.0, seed: int = 0, perturbation: Optional[float] = None
    ) -> "Demonstrations":
        """Equilibria at the true parameters from perturbed starts, plus noise."""
    def kkt(
        self, z: Optional[npt.ArrayLike] = None
    ) -> Tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], Array, Array, Array]:
        """(rows, cols, values, residual, z): the KKT Jacobian (triplets) and residual at z."""

class Demonstrations:
    """D recordings of every robot's states and controls.

    states (D, m, T+1, n), or (D, m, T, n) with initial_states (D, m, n); controls
    (D, m, T, n_u) or None (learning then fits the states only). Lists with one array per
    robot for robots of different dimensions.
    """

    def __init__(
        self,
        states: ArrayLike,
        controls: Optional[ArrayLike] = None,
        initial_states: Optional[ArrayLike] = None,
    ) -> None: ...
    @staticmethod
    def load(path: Path, scenario: Optional[Scenario] = None) -> "Demonstrations":
        """Reads .csv/.json/.npy/.npz (raises FormatError).

        Without scenario: .json (it names each robot's model), .npy and .npz (their shapes
        and NaN layout give the dimensions) are read as they are; .csv raises ValueError
        (it does not say which model each robot has).
        """
    def save(self, path: Path, scenario: Optional[Scenario] = None) -> None:
        """Writes .csv/.json/.npy/.npz, the command-line tool's layouts.

        scenario defaults to the one the demonstrations were generated from or read with
        (a .json file's models); arrays and NumPy files need it.
        """
    @property
    def states(self) -> Arrays: ...
    @property
    def controls(self) -> Optional[Arrays]: ...
    @property
    def initial_states(self) -> Arrays: ...
    def __len__(self) -> int: ...

class LearnResult:
    """What learn returns."""

    @property
    def history(self) -> List[Dict[str, Any]]:
        """Per evaluation: iter, total, losses, params, forward_seconds, backward_seconds,
        messages, bytes, forward_status, backward_status."""
    @property
    def parameters(self) -> List[Dict[str, Any]]:
        """As Scenario.parameters(), value = learned, plus true."""
    @property
    def learned(self) -> Scenario:
        """The learned scenario; learned.to_toml() is the CLI's learned.toml, byte for byte."""
    @property
    def status(self) -> str:
        """max_iterations, loss_tolerance, parameter_change, loss_stagnation, interrupted,
        solver_failure, or (the safe step rule refused even the shortest step)
        forward_not_converged, backward_not_converged, loss_increase."""
    @property
    def converged(self) -> bool: ...
    @property
    def record(self) -> Dict[str, Any]:
        """The learn.json record of the command-line tool."""
    @property
    def initial_states(self) -> List[Dict[str, Any]]:
        """Learned initial-state components (unknown_x0): demo, robot, names, guess, learned."""
    def fit(self) -> Tuple[Arrays, Arrays]:
        """The learned game's (states, controls) from the first demonstration's start."""

def learn(
    scenario: Scenario,
    demos: Demonstrations,
    grad: Optional[str] = "local",
    optimizer: Optional[str] = "gauss-newton",
    iters: Optional[int] = None,
    lr: Optional[float] = None,
    backward: str = "direct",
    solver: Optional[str] = "newton",
    callback: Optional[Callable[[Dict[str, Any]], Optional[bool]]] = None,
    loss_tol: float = 0.0,
    param_tol: float = 1e-6,
    loss_stall: float = 1e-9,
    step_rule: Optional[str] = None,
    observe: Optional[Union[str, Dict[str, Any]]] = None,
    unknown_x0: Optional[List[str]] = None,
) -> LearnResult:
    """Learns the parameters from demos.

    grad "local" (or "full"), optimizer "gauss-newton" (or "gd", "adam"; gauss-newton
    needs grad "local"), backward "direct" (or "network-flow", "network-flow-plain",
    "block-jacobi"), solver "newton" (or "best-response", "gradient-play"). iters, lr, and
    any of grad/optimizer/solver passed as None take the scenario's [learning] value, as
    `d3g learn` does without the flag. callback(record) runs on the calling thread after
    each iteration; False stops. Ctrl-C raises KeyboardInterrupt within one iteration.
    observe (a dict or inline TOML table with the keys of [learning] observe: states,
    controls, noise, weights, missing, until, seed) replaces the scenario's observation
    model; unknown_x0 (state names, e.g. ["v", "heading"]) are learned per demonstration.
    Bad names raise ScenarioError naming the key. param_tol (a step moving no parameter by
    more than it, relative to max(1, |θ|)) and loss_stall (the total loss falling by at
    most that fraction over 10 steps) stop a converged run; 0 turns either off.
    step_rule "safe" (None: the scenario's [learning] step_rule, else safe: a step is
    taken only where the forward and backward solves converge and the total loss rises
    by at most 0.1 %, else halved back) or "plain" (the paper's, unsafe).
    """

def run(
    name_or_path: str,
    out: Optional[Path] = None,
    count: Optional[int] = None,
    noise: Optional[float] = None,
    seed: Optional[int] = None,
    perturbation: Optional[float] = None,
    grad: Optional[str] = None,
    optimizer: Optional[str] = None,
    iters: Optional[int] = None,
    lr: Optional[float] = None,
    backward: str = "direct",
    solver: Optional[str] = None,
    observe: Optional[Union[str, Dict[str, Any]]] = None,
    unknown_x0: Optional[List[str]] = None,
    force: bool = False,
    step_rule: Optional[str] = None,
) -> Dict[str, Any]:
    """The d3g run experiment; returns report.json as a dict.

    Every keyword left at None takes the scenario's [learning] value, as `d3g run` does.
    With out: writes demos.csv, learned.toml, history.csv, learn.json and report.json
    there, as `d3g run` does (its figures come from the command-line tool only). out
    follows the rules of `-o`: ValueError before any work if it holds the scenario file,
    is the working directory or a parent of it, or holds files d3g did not write (unless
    force=True, which writes beside them and never removes or replaces them).
    """

class DriveResult:
    """What drive returns: the executed motion, the step-0 plan, its open-loop play."""

    @property
    def executed(self) -> Tuple[Arrays, Arrays]:
        """(states (m, steps+1, n), controls (m, steps, n_u)): true states, applied controls."""
    @property
    def plan(self) -> Tuple[Arrays, Arrays]:
        """The step-0 plan: (states (m, H+1, n), controls (m, H, n_u))."""
    @property
    def open_loop(self) -> Tuple[Arrays, Arrays]:
        """The step-0 plan's controls played open loop in the same plant, as executed."""
    @property
    def records(self) -> Dict[str, Any]:
        """Columns, one row per robot and step: robot, step, rounds (int64 arrays), solve_ms
        (float64 array), status (list of str: planned, played, miss: REASON, lost, parked)."""
    @property
    def metrics(self) -> Dict[str, Any]:
        """drive.json of `d3g drive` (the same keys)."""
    @property
    def warnings(self) -> List[str]:
        """Warnings about the drive (none yet)."""

def drive(
    scenario: Union[Scenario, str, "PathLike[str]"],
    replanner: str = "best-response",
    horizon: Union[str, int] = "shrinking",
    steps: Optional[int] = None,
    replan_every: int = 1,
    budget_ms: Optional[float] = None,
    noise: float = 0.0,
    measurement_noise: float = 0.0,
    mismatch: float = 0.0,
    delay: int = 0,
    substeps: int = 10,
    seed: int = 0,
    kill: Optional[Union[str, Tuple[int, int], Sequence[Union[str, Tuple[int, int]]]]] = None,
    goal_tolerance: float = 0.05,
    sweep: str = "colored",
    max_rounds: int = 200,
    park: bool = True,
    learned: Optional[Union[Scenario, Path]] = None,
    generalize: bool = False,
) -> DriveResult:
    """Drives the team closed loop with its game in the built-in plant, as `d3g drive`.

    Keywords and defaults are the command line's flags: replanner "best-response" (or
    "local", "newton"), horizon "shrinking" or a number of steps, kill [(robot, step), ...]
    or ["2@20"], park=False is --no-park, learned a learned.toml path or a Scenario,
    generalize drives the [generalize] scene. A bad value raises ValueError naming the
    keyword; an initial plan that cannot be solved raises SolverError. Runs with the GIL
    released; Ctrl-C raises KeyboardInterrupt.
    """
