//! Scenario files (TOML): parsing, validation and the built-in scenarios.
//!
//! The library does no file I/O: callers pass the text and an `origin` (the file path or
//! `builtin:NAME`) that every error message names. Schema: `docs/scenario-format.md`.
//!
//! The text is parsed into a `toml::Table` and walked by hand, so that every refusal names
//! the exact key path (`robots[2].x0`, `objective[1].weight`, `graph.kind`) and what was
//! expected. Indices in key paths count from 0, like robot indices in `graph.edges`.

mod observe;
mod params;
mod rewrite;
mod study;
mod terms;
mod ties;
mod values;

pub use observe::{observation_toml, parse_observation, parse_unknown_x0, OBSERVE_KEYS};
pub use rewrite::rewrite;
pub use study::{parse_study, Study, StudyGame};

use crate::cost::Obstacle;
use crate::error::GameError;
use crate::forward::{SolverKind, Sweep};
use crate::game::{Game, ParamSource, Robot};
use crate::graph::{Graph, GraphKind};
use crate::learn::{GradientMode, OptimizerKind};
use crate::model::{self, DynModel, BUILTIN_MODELS};
use params::{parse_dynamics, parse_objective_list, DynPartial, Scope, TermSpec};
use std::collections::BTreeMap;
use std::fmt;
use std::sync::Arc;
use toml::{Table, Value};
use values::{
    as_array, as_nonnegative, as_numbers, as_positive, as_str, as_table, as_usize, as_usize_min,
    as_vec2, index, join, Ctx, Res, Tab,
};

/// A parsed scenario: the game with its true parameters, plus the learning set-up.
#[derive(Clone)]
pub struct Scenario {
    /// Scenario name.
    pub name: String,
    /// One-paragraph description.
    pub description: String,
    /// The game with the parameters' true values (`weight`, `radius`, …).
    pub game: Game,
    /// Per robot, the initial guess θ_i for learning (`init`, else the true value).
    pub init: Vec<Vec<f64>>,
    /// Optional `[learning]` settings.
    pub learning: LearningSpec,
    /// Optional `[generalize]` setting: a new scene solved with the learned parameters.
    pub generalize: Option<Generalization>,
    /// The TOML text it was parsed from (what [`rewrite`] edits).
    text: String,
}

impl Scenario {
    /// A scenario built in code (benchmarks), not parsed from a file: it has no TOML text,
    /// so [`rewrite`] of it gives only the header.
    pub fn from_game(name: &str, game: Game, init: Vec<Vec<f64>>, learning: LearningSpec) -> Self {
        Scenario {
            name: name.to_string(),
            description: String::new(),
            game,
            init,
            learning,
            generalize: None,
            text: String::new(),
        }
    }

    /// The TOML text the scenario was parsed from, comments and layout included.
    pub fn text(&self) -> &str {
        &self.text
    }
}

/// The `[generalize]` table: the same objective in a new scene (more robots, new obstacles,
/// new goals), solved with the learned parameters (see [`transfer`]).
#[derive(Clone)]
pub struct Generalization {
    /// What the new scene tests.
    pub description: String,
    /// The new game, with the scenario's true parameter values (learned values replace
    /// them through [`transfer`]).
    pub game: Game,
}

/// Keys `[generalize]` may replace; everything else (the objective, dynamics defaults) is
/// the learned game's.
pub const GENERALIZE_KEYS: &[&str] = &[
    "description",
    "horizon",
    "dt",
    "graph",
    "obstacles",
    "robots",
];

/// The optional `[learning]` table: defaults for `d3g demo` / `d3g learn` / `d3g run`.
#[derive(Debug, Clone, PartialEq)]
pub struct LearningSpec {
    /// Number of demonstrations.
    pub demos: usize,
    /// Standard deviation of the noise added to demonstrations.
    pub noise: f64,
    /// Random seed.
    pub seed: u64,
    /// Scale of the initial-state perturbation between demonstrations (m, and m/s, rad …).
    pub perturbation: f64,
    /// Learning rate.
    pub lr: f64,
    /// Learning iterations.
    pub iters: usize,
    /// Update rule (`optimizer = "adam"`).
    pub optimizer: OptimizerKind,
    /// Gradient mode (`grad = "full"`).
    pub grad: GradientMode,
    /// Forward solver used while learning, warm-started (`solver = "newton"`).
    pub solver: SolverKind,
    /// Forward solver for solves from a cold start: demonstrations, the generalisation
    /// run (`cold_solver`, default: `solver`).
    pub cold_solver: SolverKind,
    /// Response order of best-response solves (`sweep = "jacobi"` or `"colored"`).
    pub sweep: Sweep,
    /// Tied parameters (`tie = ["collision.weight"]`): each tie's copies are one unknown.
    pub ties: Vec<crate::learn::Tie>,
    /// What the demonstrations observe (`observe = { states = ["px", "py"], … }`):
    /// applied to generated demonstrations (mask and noise) and to loaded ones (mask).
    pub observe: crate::observe::Observation,
    /// Initial-state components learned per demonstration (`unknown_x0 = ["v"]`).
    pub unknown_x0: Vec<String>,
    /// Which learning steps are taken (`step_rule = "plain"`: the paper's, unsafe).
    pub step_rule: crate::learn::StepRule,
}

impl Default for LearningSpec {
    fn default() -> Self {
        LearningSpec {
            demos: 3,
            noise: 0.0,
            seed: 0,
            perturbation: 0.1,
            lr: 0.05,
            iters: 200,
            // The method that recovers the parameters on every built-in scenario (issue 12:
            // adam with the full gradient moved a noisy 6-unicycle crossing away from the
            // truth); a table that sets `grad = "full"` alone gets adam (gauss-newton
            // needs the local gradient).
            optimizer: OptimizerKind::GaussNewton,
            grad: GradientMode::Local,
            solver: SolverKind::Newton,
            cold_solver: SolverKind::Newton,
            sweep: Sweep::Jacobi,
            ties: Vec::new(),
            observe: crate::observe::Observation::default(),
            unknown_x0: Vec::new(),
            step_rule: crate::learn::StepRule::Safe,
        }
    }
}

/// A scenario that cannot be used, with where and why.
#[derive(Debug, Clone, PartialEq)]
pub struct ScenarioError {
    /// File path or `builtin:NAME`.
    pub origin: String,
    /// The offending key, e.g. `robots[2].x0` or `graph.kind`; empty for TOML syntax
    /// errors (the message gives line and column).
    pub key: String,
    /// What was expected.
    pub message: String,
}

impl fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.key.is_empty() {
            write!(f, "{}: {}", self.origin, self.message)
        } else {
            write!(f, "{}: {}: {}", self.origin, self.key, self.message)
        }
    }
}

impl std::error::Error for ScenarioError {}

/// Names of the cost terms an objective entry's `term` accepts (registered in one table,
/// with their constructors, data keys and default bounds).
pub const TERM_NAMES: &[&str] = &terms::NAMES;

/// Default lower bound of weights, `radius`, `distance` and dynamics parameters.
pub const MIN_POSITIVE: f64 = 1e-6;

/// Built-in scenarios, `(name, TOML text)`, from the repository's `scenarios/` folder.
const BUILTINS: &[(&str, &str)] = &[
    (
        "lq-formation",
        include_str!("../../../scenarios/lq-formation.toml"),
    ),
    (
        "unicycle-crossing",
        include_str!("../../../scenarios/unicycle-crossing.toml"),
    ),
    ("swap", include_str!("../../../scenarios/swap.toml")),
    (
        "formation-gap",
        include_str!("../../../scenarios/formation-gap.toml"),
    ),
    ("payload", include_str!("../../../scenarios/payload.toml")),
    (
        "formation-hetero",
        include_str!("../../../scenarios/formation-hetero.toml"),
    ),
    (
        "quadrotor-line",
        include_str!("../../../scenarios/quadrotor-line.toml"),
    ),
];

/// Name of the scenario `d3g solve` uses when given none.
pub const DEFAULT_SCENARIO: &str = "lq-formation";

/// The built-in scenarios: `(name, TOML text)`.
pub fn builtins() -> Vec<(&'static str, &'static str)> {
    BUILTINS.to_vec()
}

/// Parses the built-in scenario of this name, or `None`.
pub fn builtin(name: &str) -> Option<Result<Scenario, ScenarioError>> {
    builtins()
        .into_iter()
        .find(|(n, _)| *n == name)
        .map(|(n, t)| parse(t, &format!("builtin:{n}")))
}

const TOP_KEYS: &[&str] = &[
    "name",
    "description",
    "horizon",
    "dt",
    "graph",
    "obstacles",
    "dynamics",
    "robots",
    "objective",
    "learning",
    "generalize",
];
const ROBOT_KEYS: &[&str] = &["model", "x0", "goal", "slot", "dynamics", "objective"];

/// Parses and validates a scenario.
pub fn parse(text: &str, origin: &str) -> Result<Scenario, ScenarioError> {
    let ctx = Ctx { origin };
    let root: Table = text.parse().map_err(|e| ctx.syntax(text, &e))?;
    let mut scenario = parse_root(&ctx, &root)?;
    if let Some(v) = root.get("generalize") {
        scenario.generalize = Some(parse_generalize(&ctx, &root, v)?);
    }
    scenario.text = text.to_string();
    Ok(scenario)
}

/// `[generalize]`: the scenario with the listed keys replaced, parsed like a scenario;
/// errors name `generalize.KEY` for the replaced keys.
fn parse_generalize(ctx: &Ctx, root: &Table, v: &Value) -> Res<Generalization> {
    let table = as_table(ctx, "generalize", v, "a table ([generalize])")?;
    let tab = Tab {
        ctx,
        path: "generalize",
        table,
    };
    tab.check_keys(GENERALIZE_KEYS, " in [generalize]")?;
    let description = tab
        .opt("description", as_str)?
        .unwrap_or_default()
        .to_string();
    let mut merged = root.clone();
    merged.remove("generalize");
    merged.remove("learning");
    for (k, val) in table {
        if k != "description" {
            merged.insert(k.clone(), val.clone());
        }
    }
    let replaced = |key: &str| {
        let head = key.split(['.', '[']).next().unwrap_or("");
        table.contains_key(head)
    };
    let mut sc = parse_root(ctx, &merged).map_err(|mut e| {
        if replaced(&e.key) {
            e.key = format!("generalize.{}", e.key);
        } else {
            e.message = format!("{} (in the [generalize] scene)", e.message);
        }
        e
    })?;
    // Sources name the keys as the file has them.
    for p in sc.game.robots.iter_mut().flat_map(|r| &mut r.params) {
        if let ParamSource::Global(k) | ParamSource::Robot(k) = &mut p.source {
            if replaced(k) {
                *k = format!("generalize.{k}");
            }
        }
    }
    Ok(Generalization {
        description,
        game: sc.game,
    })
}

/// Parses a scenario's tables (everything but `[generalize]`).
fn parse_root(ctx: &Ctx, root: &Table) -> Res<Scenario> {
    let ctx = *ctx;
    let top = Tab {
        ctx: &ctx,
        path: "",
        table: root,
    };
    top.check_keys(TOP_KEYS, " at the top level")?;
    let name = top.need("name", "a string", as_str)?.to_string();
    if name.trim().is_empty() {
        return ctx.err("name", "expected a non-empty string");
    }
    let description = top
        .opt("description", as_str)?
        .unwrap_or_default()
        .to_string();
    let horizon = top.need("horizon", "an integer ≥ 1 (time steps)", |c, k, v| {
        as_usize_min(c, k, v, 1)
    })?;
    let dt = top.need("dt", "a positive number (seconds per step)", as_positive)?;

    let obstacles = parse_obstacles(&ctx, root.get("obstacles"))?;
    let robot_specs = match root.get("robots") {
        None => match misplaced(root, "robots") {
            // `robots = []` written below a [table] header belongs to that table.
            Some(path) => {
                return ctx.err(
                    "robots",
                    format!(
                        "missing at the top level; found `{path}` instead (a `robots = …` line \
                         below a [table] header belongs to that table: put it before the first \
                         header, or write [[robots]] entries); at least one robot is needed"
                    ),
                )
            }
            None => parse_robots(&ctx, None, horizon)?,
        },
        v => parse_robots(&ctx, v, horizon)?,
    };
    let global_dynamics = match root.get("dynamics") {
        Some(v) => parse_dynamics(&ctx, "dynamics", v, None)?,
        None => BTreeMap::new(),
    };
    for (pname, spec) in &global_dynamics {
        if !robot_specs
            .iter()
            .any(|r| r.model.param_names().contains(&pname.as_str()))
        {
            let mut known: Vec<&str> = robot_specs
                .iter()
                .flat_map(|r| r.model.param_names().iter().copied())
                .collect();
            known.sort_unstable();
            known.dedup();
            return ctx.err(
                &spec.key,
                format!(
                    "no robot's model has a dynamics parameter `{pname}`; the models here have: {}",
                    list_or_none(&known)
                ),
            );
        }
    }
    let objective = parse_objective_list(
        &ctx,
        "objective",
        root.get("objective"),
        horizon,
        Scope::Global,
    )?;

    let mut robots = Vec::with_capacity(robot_specs.len());
    let mut init = Vec::with_capacity(robot_specs.len());
    for (i, spec) in robot_specs.iter().enumerate() {
        let (robot, theta0) = build_robot(&ctx, i, spec, &global_dynamics, &objective)?;
        robots.push(robot);
        init.push(theta0);
    }

    let positions: Vec<[f64; 2]> = robots.iter().map(|r| r.model.kin_f64(&r.x0).pos).collect();
    let graph = parse_graph(&ctx, root.get("graph"), &positions)?;
    let mut learning = match root.get("learning") {
        Some(v) => parse_learning(&ctx, v)?,
        None => LearningSpec::default(),
    };

    let game = Game {
        horizon,
        dt,
        robots,
        graph,
        obstacles,
    };
    game.validate().map_err(|e| game_error(&ctx, e))?;
    if let Some(v) = root.get("learning").and_then(|l| l.get("tie")) {
        learning.ties = ties::parse_ties(&ctx, v, &game, &init)?;
    }
    observe::check(&ctx, &game, &learning.observe, &learning.unknown_x0)?;
    Ok(Scenario {
        name,
        description,
        game,
        init,
        learning,
        generalize: None,
        text: String::new(),
    })
}

fn game_error(ctx: &Ctx, e: GameError) -> ScenarioError {
    match e {
        GameError::Graph(m) => ctx.error("graph", m),
        GameError::Robot { robot, message } => ctx.error(&index("robots", robot), message),
        GameError::NotStrictlyConvex { robot, .. } => {
            ctx.error(&index("robots", robot), e.to_string())
        }
        GameError::Invalid(m) => ctx.error("", m),
    }
}

fn list_or_none(names: &[&str]) -> String {
    if names.is_empty() {
        "none".to_string()
    } else {
        names.join(", ")
    }
}

// ---------------------------------------------------------------------------------------
// Robots.

struct RobotSpec {
    path: String,
    model: Arc<dyn DynModel>,
    x0: Vec<f64>,
    goal: [f64; 2],
    slot: [f64; 2],
    dynamics: BTreeMap<String, DynPartial>,
    objective: Vec<TermSpec>,
}

/// The key path of a `key` inside a top-level table or array of tables (`objective[2].robots`).
fn misplaced(root: &Table, key: &str) -> Option<String> {
    root.iter().find_map(|(name, v)| match v {
        Value::Table(t) if t.contains_key(key) => Some(format!("{name}.{key}")),
        Value::Array(a) => a.iter().enumerate().find_map(|(i, e)| {
            e.as_table()
                .filter(|t| t.contains_key(key))
                .map(|_| format!("{name}[{i}].{key}"))
        }),
        _ => None,
    })
}

fn parse_robots(ctx: &Ctx, v: Option<&Value>, horizon: usize) -> Res<Vec<RobotSpec>> {
    let expected = "an array of tables ([[robots]] entries), at least one";
    let Some(v) = v else {
        return ctx.err(
            "robots",
            format!("missing required key (expected {expected})"),
        );
    };
    let list = as_array(ctx, "robots", v, expected)?;
    if list.is_empty() {
        return ctx.err("robots", format!("expected {expected}, got an empty list"));
    }
    let mut out = Vec::with_capacity(list.len());
    for (i, rv) in list.iter().enumerate() {
        let path = index("robots", i);
        let table = as_table(ctx, &path, rv, "a table (a [[robots]] entry)")?;
        let tab = Tab {
            ctx,
            path: &path,
            table,
        };
        tab.check_keys(ROBOT_KEYS, " in a robot")?;
        let mname = tab.need("model", "a model name", as_str)?;
        let Some(model) = model::builtin(mname) else {
            return ctx.err(
                &tab.key("model"),
                format!(
                    "unknown model `{mname}`; expected one of: {}",
                    BUILTIN_MODELS.join(", ")
                ),
            );
        };
        let states = model.state_names();
        let what = format!("model `{}` has states {}", model.name(), states.join(", "));
        let x0 = tab.need(
            "x0",
            &format!("an array of {} numbers ({what})", states.len()),
            |c, k, v| as_numbers(c, k, v, Some(states.len()), &what),
        )?;
        let goal = tab.need("goal", "[x, y] in metres", as_vec2)?;
        let slot = tab.opt("slot", as_vec2)?.unwrap_or([0.0, 0.0]);
        let dynamics = match tab.get("dynamics") {
            Some(d) => parse_dynamics(ctx, &tab.key("dynamics"), d, Some(model.as_ref()))?,
            None => BTreeMap::new(),
        };
        let objective = parse_objective_list(
            ctx,
            &tab.key("objective"),
            tab.get("objective"),
            horizon,
            Scope::Robot,
        )?;
        out.push(RobotSpec {
            path,
            model,
            x0,
            goal,
            slot,
            dynamics,
            objective,
        });
    }
    Ok(out)
}

/// Robot `i` with its dynamics and cost terms, and its initial guess θ_i.
fn build_robot(
    ctx: &Ctx,
    i: usize,
    spec: &RobotSpec,
    global_dynamics: &BTreeMap<String, DynPartial>,
    objective: &[TermSpec],
) -> Res<(Robot, Vec<f64>)> {
    let mut robot = Robot::new(spec.model.clone(), spec.x0.clone(), spec.goal);
    robot.slot = spec.slot;
    let mut inits = Vec::new();

    let names = spec.model.param_names().to_vec();
    for (k, pname) in names.iter().enumerate() {
        let idx = robot.model_params[k];
        let base = DynPartial::at(join(&join(&spec.path, "dynamics"), pname));
        let mut d = global_dynamics
            .get(*pname)
            .map_or(base.clone(), |g| base.merged(g));
        if let Some(o) = spec.dynamics.get(*pname) {
            d = d.merged(o);
        }
        let p = d.finish(robot.params[idx].value);
        p.check(ctx, &format!("robot {i}'s `dynamics.{pname}`"))?;
        p.apply(&mut robot, idx, &mut inits);
    }

    // Global entries, each replaced by the robot's entry of the same term; then the
    // robot's other entries.
    let mut terms: Vec<&TermSpec> = objective
        .iter()
        .map(|g| {
            spec.objective
                .iter()
                .find(|r| r.term == g.term)
                .unwrap_or(g)
        })
        .collect();
    terms.extend(
        spec.objective
            .iter()
            .filter(|r| !objective.iter().any(|g| g.term == r.term)),
    );
    for ts in terms {
        let term = ts.instantiate(ctx, i, spec.model.as_ref())?;
        let weight = ts.field("weight").map_or(0.0, |s| s.value);
        let tw = if ts.has_terminal_weight {
            ts.field("terminal_weight").map(|s| s.value)
        } else {
            None
        };
        let ti = robot.add_term(term, weight, tw);
        let inst = robot.terms[ti].clone();
        for (f, ps) in &ts.fields {
            let idx = match f.as_str() {
                "weight" => Some(inst.weight),
                "terminal_weight" => Some(inst.terminal_weight),
                p => inst
                    .term
                    .param_names()
                    .iter()
                    .position(|n| *n == p)
                    .and_then(|k| inst.params.get(k).copied()),
            };
            if let Some(idx) = idx {
                ps.apply(&mut robot, idx, &mut inits);
            }
        }
        default_goal_point(&mut robot, ti);
    }
    let mut theta0 = robot.theta();
    for (k, v) in inits {
        theta0[k] = v;
    }
    Ok((robot, theta0))
}

/// A `goal_point` term's coordinates that no key set are the robot's `goal`.
fn default_goal_point(robot: &mut Robot, ti: usize) {
    let inst = &robot.terms[ti];
    if inst.term.name() != "goal_point" {
        return;
    }
    for (c, &idx) in inst.params.clone().iter().enumerate().take(2) {
        if robot.params[idx].source == ParamSource::Default {
            robot.params[idx].value = robot.goal[c];
        }
    }
}

// ---------------------------------------------------------------------------------------
// Scene, graph and learning.

fn parse_obstacles(ctx: &Ctx, v: Option<&Value>) -> Res<Vec<Obstacle>> {
    let Some(v) = v else {
        return Ok(Vec::new());
    };
    let list = as_array(
        ctx,
        "obstacles",
        v,
        "an array of tables ([[obstacles]] entries)",
    )?;
    let mut out = Vec::with_capacity(list.len());
    for (k, o) in list.iter().enumerate() {
        let path = index("obstacles", k);
        let table = as_table(ctx, &path, o, "a table { center = [x, y], radius = R }")?;
        let tab = Tab {
            ctx,
            path: &path,
            table,
        };
        tab.check_keys(&["center", "radius"], " in an obstacle")?;
        let center = tab.need("center", "[x, y] in metres", as_vec2)?;
        let radius = tab.need("radius", "a positive number (metres)", as_positive)?;
        out.push(Obstacle { center, radius });
    }
    Ok(out)
}

fn parse_graph(ctx: &Ctx, v: Option<&Value>, positions: &[[f64; 2]]) -> Res<Graph> {
    let m = positions.len();
    const KINDS: &str = "complete, ring, path, star, knn, edges";
    let kind = match v {
        None => GraphKind::Complete,
        Some(v) => {
            let table = as_table(ctx, "graph", v, "a table ([graph] with `kind`)")?;
            let tab = Tab {
                ctx,
                path: "graph",
                table,
            };
            let kname = tab.need("kind", &format!("one of: {KINDS}"), as_str)?;
            let allowed: &[&str] = match kname {
                "knn" => &["kind", "k"],
                "edges" => &["kind", "edges"],
                _ => &["kind"],
            };
            let kind = match kname {
                "complete" => GraphKind::Complete,
                "ring" => GraphKind::Ring,
                "path" => GraphKind::Path,
                "star" => GraphKind::Star,
                "knn" | "edges" => GraphKind::Edges(Vec::new()),
                _ => {
                    return ctx.err(
                        "graph.kind",
                        format!("unknown graph kind `{kname}`; expected one of: {KINDS}"),
                    )
                }
            };
            tab.check_keys(allowed, &format!(" for kind = \"{kname}\""))?;
            match kname {
                "knn" => {
                    let k =
                        tab.need("k", "an integer ≥ 1 (neighbours per robot)", |c, k, v| {
                            as_usize_min(c, k, v, 1)
                        })?;
                    if m > 1 && k >= m {
                        return ctx.err(
                            "graph.k",
                            format!(
                                "expected at most {} neighbours ({m} robots), got {k}",
                                m - 1
                            ),
                        );
                    }
                    GraphKind::Knn(k)
                }
                "edges" => GraphKind::Edges(parse_edges(ctx, &tab, m)?),
                _ => kind,
            }
        }
    };
    Graph::build(&kind, m, positions).map_err(|e| {
        let msg = match e {
            GameError::Graph(s) => s,
            e => e.to_string(),
        };
        let key = match kind {
            GraphKind::Knn(_) => "graph.k",
            GraphKind::Edges(_) => "graph.edges",
            _ => "graph",
        };
        ctx.error(key, format!("{msg}; expected a connected graph"))
    })
}

fn parse_edges(ctx: &Ctx, tab: &Tab, m: usize) -> Res<Vec<[usize; 2]>> {
    let expected = "an array of robot-index pairs [[a, b], …]";
    let list = tab.need("edges", expected, |c, k, v| as_array(c, k, v, expected))?;
    let key = tab.key("edges");
    let mut out = Vec::with_capacity(list.len());
    for (k, e) in list.iter().enumerate() {
        let ek = index(&key, k);
        let pair = as_array(ctx, &ek, e, "a pair [a, b] of robot indices")?;
        if pair.len() != 2 {
            return ctx.err(
                &ek,
                format!(
                    "expected a pair [a, b] of robot indices, got {} element(s)",
                    pair.len()
                ),
            );
        }
        let a = as_usize(ctx, &index(&ek, 0), &pair[0])?;
        let b = as_usize(ctx, &index(&ek, 1), &pair[1])?;
        for x in [a, b] {
            if x >= m {
                return ctx.err(
                    &ek,
                    format!(
                        "robot index {x} is out of range; expected 0..={} ({m} robots)",
                        m - 1
                    ),
                );
            }
        }
        if a == b {
            return ctx.err(
                &ek,
                format!("[{a}, {b}] is a self-loop; expected two different robots"),
            );
        }
        out.push([a, b]);
    }
    Ok(out)
}

fn parse_learning(ctx: &Ctx, v: &Value) -> Res<LearningSpec> {
    let table = as_table(ctx, "learning", v, "a table ([learning])")?;
    let tab = Tab {
        ctx,
        path: "learning",
        table,
    };
    tab.check_keys(
        &[
            "demos",
            "noise",
            "seed",
            "perturbation",
            "lr",
            "iters",
            "optimizer",
            "grad",
            "solver",
            "cold_solver",
            "sweep",
            "tie",
            "observe",
            "unknown_x0",
            "step_rule",
        ],
        " in [learning]",
    )?;
    let d = LearningSpec::default();
    let solver = tab.opt("solver", parsed)?.unwrap_or(d.solver);
    let grad = tab.opt("grad", parsed)?.unwrap_or(d.grad);
    Ok(LearningSpec {
        demos: tab
            .opt("demos", |c, k, v| as_usize_min(c, k, v, 1))?
            .unwrap_or(d.demos),
        noise: tab.opt("noise", as_nonnegative)?.unwrap_or(d.noise),
        seed: tab.opt("seed", as_usize)?.map_or(d.seed, |s| s as u64),
        perturbation: tab
            .opt("perturbation", as_nonnegative)?
            .unwrap_or(d.perturbation),
        lr: tab.opt("lr", as_positive)?.unwrap_or(d.lr),
        iters: tab.opt("iters", as_usize)?.unwrap_or(d.iters),
        optimizer: tab
            .opt("optimizer", parsed)?
            .unwrap_or(if grad == GradientMode::Full {
                OptimizerKind::Adam
            } else {
                d.optimizer
            }),
        grad,
        solver,
        cold_solver: tab.opt("cold_solver", parsed)?.unwrap_or(solver),
        sweep: tab.opt("sweep", parsed)?.unwrap_or(d.sweep),
        // Resolved against the game once it is built.
        ties: Vec::new(),
        observe: tab
            .opt("observe", observe::parse_observe)?
            .unwrap_or_default(),
        unknown_x0: tab.opt("unknown_x0", observe::names)?.unwrap_or_default(),
        step_rule: tab.opt("step_rule", parsed)?.unwrap_or(d.step_rule),
    })
}

/// A string value parsed with `FromStr` (whose error lists the accepted names).
fn parsed<T: std::str::FromStr<Err = String>>(ctx: &Ctx, key: &str, v: &Value) -> Res<T> {
    let text = as_str(ctx, key, v)?;
    text.parse().map_err(|e: String| ctx.error(key, e))
}

/// Learned parameters for a new game (the generalisation scene): each of its robots takes,
/// for every parameter, the mean of the learned values of the training robots with the
/// same model that learned the same parameter (the same [`ParamId`](crate::game::ParamId):
/// dynamics parameter, or term and field; a robot-type mapping; for a team of one model it
/// is the team mean). Parameters that were not learned keep the new game's
/// values. Refuses a robot whose model no training robot had.
pub fn transfer(
    trained: &Game,
    learned: &[Vec<f64>],
    target: &Game,
) -> Result<Vec<Vec<f64>>, String> {
    target
        .robots
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let name = r.model.name();
            let peers: Vec<usize> = (0..trained.robots.len())
                .filter(|&j| trained.robots[j].model.name() == name)
                .collect();
            if peers.is_empty() {
                return Err(format!(
                    "robot {i} has model `{name}`, which no training robot had: nothing was learned for it"
                ));
            }
            Ok(r.params
                .iter()
                .map(|p| {
                    let values: Vec<f64> = peers
                        .iter()
                        .filter_map(|&j| {
                            let tr = &trained.robots[j];
                            tr.params
                                .iter()
                                .position(|q| q.id == p.id && q.learnable)
                                .map(|k| learned[j][k])
                        })
                        .collect();
                    if values.is_empty() {
                        p.value
                    } else {
                        values.iter().sum::<f64>() / values.len() as f64
                    }
                })
                .collect())
        })
        .collect()
}
