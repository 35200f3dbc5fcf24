//! Scenario files: the built-ins parse, valid files mean what `docs/scenario-format.md` says,
//! and every kind of bad file is refused with an error naming the file, the key and what was
//! expected.

use d3g::scenario::{self, Scenario, ScenarioError};

const ORIGIN: &str = "bad.toml";

/// A small valid scenario the refusal tests mutate: two double integrators and a unicycle.
const BASE: &str = r#"name = "base"
horizon = 10
dt = 0.1

[graph]
kind = "path"

[[objective]]
term = "goal"
weight = 1.0

[[objective]]
term = "control"
weight = 0.1

[[robots]]
model = "double_integrator"
x0 = [0.0, 0.0, 0.0, 0.0]
goal = [1.0, 1.0]

[[robots]]
model = "double_integrator"
x0 = [1.0, 0.0, 0.0, 0.0]
goal = [2.0, 1.0]

[[robots]]
model = "unicycle"
x0 = [2.0, 0.0, 0.0, 0.0]
goal = [3.0, 1.0]
"#;

fn parse(text: &str) -> Result<Scenario, ScenarioError> {
    scenario::parse(text, ORIGIN)
}

/// The refusal of `text` (which must not parse).
fn err(text: &str) -> ScenarioError {
    match parse(text) {
        Ok(_) => panic!("expected a refusal, but the scenario parsed"),
        Err(e) => e,
    }
}

fn ok(text: &str) -> Scenario {
    parse(text).unwrap_or_else(|e| panic!("expected a valid scenario, got: {e}"))
}

/// `BASE` with `from` replaced by `to` (which must occur).
fn with(from: &str, to: &str) -> String {
    assert!(BASE.contains(from), "test bug: `{from}` is not in BASE");
    BASE.replacen(from, to, 1)
}

/// `BASE` with `extra` appended (new tables / arrays of tables).
fn plus(extra: &str) -> String {
    format!("{BASE}\n{extra}\n")
}

/// `extra` top-level keys, then `BASE`.
fn before(extra: &str) -> String {
    format!("{extra}\n{BASE}")
}

/// Asserts that `text` is refused at `key` with a message containing `expected`, and that
/// the one-line Display names the origin and the key.
#[track_caller]
fn refused(text: &str, key: &str, expected: &str) {
    let e = match parse(text) {
        Ok(_) => panic!("expected a refusal at `{key}`, but the scenario parsed"),
        Err(e) => e,
    };
    let line = e.to_string();
    assert_eq!(e.origin, ORIGIN, "{line}");
    assert_eq!(e.key, key, "wrong key in: {line}");
    assert!(
        e.message.contains(expected),
        "message should contain `{expected}`: {line}"
    );
    assert!(line.starts_with(&format!("{ORIGIN}: {key}: ")), "{line}");
    assert!(!line.contains('\n'), "error should be one line: {line}");
}

// ---------------------------------------------------------------------------------------
// Built-ins.

#[test]
fn every_builtin_parses_with_a_description() {
    let all = scenario::builtins();
    let names: Vec<&str> = all.iter().map(|(n, _)| *n).collect();
    assert_eq!(
        names,
        [
            "lq-formation",
            "unicycle-crossing",
            "swap",
            "formation-gap",
            "payload",
            "formation-hetero",
            "quadrotor-line"
        ]
    );
    for (name, _) in all {
        let s = scenario::builtin(name)
            .expect("listed")
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(s.name, name);
        assert!(s.description.len() > 40, "{name} needs a description");
        assert!(
            !s.description.contains('\\'),
            "{name}: stray line continuation"
        );
        assert_eq!(s.init.len(), s.game.robots.len());
        for (r, init) in s.game.robots.iter().zip(&s.init) {
            assert_eq!(init.len(), r.params.len());
            for (p, v) in r.params.iter().zip(init) {
                assert!(*v >= p.lower && *v <= p.upper, "{name}: {} init", p.name);
            }
        }
        assert!(
            s.game
                .robots
                .iter()
                .any(|r| r.params.iter().any(|p| p.learnable)),
            "{name} learns something"
        );
    }
    assert!(scenario::builtin("no-such-scenario").is_none());
    assert!(scenario::builtin(scenario::DEFAULT_SCENARIO).is_some());
}

#[test]
fn builtin_lq_formation_is_the_specified_lq_game() {
    let s = scenario::builtin("lq-formation").unwrap().unwrap();
    let g = &s.game;
    assert_eq!((g.robots.len(), g.horizon, g.dt), (4, 50, 0.1));
    assert_eq!(g.graph.edges(), vec![[0, 1], [1, 2], [2, 3]]);
    for (i, r) in g.robots.iter().enumerate() {
        assert_eq!(r.model.name(), "double_integrator");
        assert_eq!(r.x0, vec![i as f64, 0.0, 0.0, 0.0]);
        assert!((r.goal[1] - 4.0).abs() < 0.3);
        assert!((r.slot[0] - 0.8 * i as f64).abs() < 1e-12 && r.slot[1] == 0.0);
        let p = |n: &str| &r.params[r.param_index(n).unwrap()];
        assert_eq!(p("goal.weight").value, 1.0);
        assert_eq!(p("goal.terminal_weight").value, 10.0);
        assert_eq!(p("control.weight").value, 0.1);
        assert_eq!(p("formation.weight").value, 1.0);
        assert!(p("goal.weight").learnable && p("goal.terminal_weight").learnable);
        assert!(p("formation.weight").learnable && !p("control.weight").learnable);
        for (k, q) in r.params.iter().enumerate() {
            let off = (s.init[i][k] - q.value).abs() / q.value;
            let want = if q.learnable { 0.5 } else { 0.0 };
            assert!(
                (off - want).abs() < 1e-12,
                "{}: init {}",
                q.name,
                s.init[i][k]
            );
        }
    }
}

#[test]
fn builtin_unicycle_crossing_learns_weights_and_accel_gain() {
    let s = scenario::builtin("unicycle-crossing").unwrap().unwrap();
    let g = &s.game;
    assert_eq!((g.robots.len(), g.horizon, g.dt), (4, 60, 0.1));
    assert_eq!(g.graph.edge_count(), 6);
    assert_eq!(g.obstacles.len(), 1);
    let ob = g.obstacles[0];
    assert_eq!(ob.radius, 0.3);
    let off_centre = ob.center[0].hypot(ob.center[1]);
    assert!(off_centre > 0.05 && off_centre < 0.8);
    for (i, r) in g.robots.iter().enumerate() {
        assert_eq!(r.model.name(), "unicycle");
        // Start on a side of the 4 m square, goal on the opposite side.
        let (x, y) = (r.x0[0], r.x0[1]);
        assert!((x.abs().max(y.abs()) - 2.0).abs() < 1e-9);
        assert!((r.goal[0] + x).abs() < 0.5 && (r.goal[1] + y).abs() < 0.5);
        let k = r.param_index("dynamics.accel_gain").unwrap();
        assert!(r.params[k].learnable);
        assert_eq!((r.params[k].value, s.init[i][k]), (1.0, 1.5));
        for n in ["goal.weight", "goal.terminal_weight", "collision.weight"] {
            assert!(r.params[r.param_index(n).unwrap()].learnable, "{n}");
        }
        let val = |n: &str| r.params[r.param_index(n).unwrap()].value;
        assert_eq!(val("collision.radius"), 0.6);
        assert_eq!(val("obstacle.radius"), 0.4);
        assert_eq!(val("goal.terminal_weight"), 20.0);
    }
    // Not perfectly symmetric: no two robots' start offsets from the axes agree.
    let offsets: Vec<f64> = g
        .robots
        .iter()
        .map(|r| r.x0[0].abs().min(r.x0[1].abs()))
        .collect();
    for a in 0..4 {
        for b in a + 1..4 {
            assert!((offsets[a] - offsets[b]).abs() > 1e-3);
        }
    }
}

#[test]
fn builtin_swap_has_six_burgers_with_enough_time() {
    let s = scenario::builtin("swap").unwrap().unwrap();
    let g = &s.game;
    assert_eq!(g.robots.len(), 6);
    assert_eq!(g.graph.edge_count(), 15);
    assert!(g.horizon as f64 * g.dt >= 16.0);
    for r in &g.robots {
        assert_eq!(r.model.name(), "burger");
        assert!((r.x0[0].hypot(r.x0[1]) - 1.5).abs() < 1e-3);
        // Roughly opposite, but not exactly.
        let d = (r.goal[0] + r.x0[0]).hypot(r.goal[1] + r.x0[1]);
        assert!(d > 0.05 && d < 0.4, "goal offset {d}");
        assert!(r.terms.iter().any(|t| t.term.name() == "collision"));
    }
}

// ---------------------------------------------------------------------------------------
// What valid files mean.

#[test]
fn base_scenario_gets_defaults_and_tied_terminal_weight() {
    let s = ok(BASE);
    assert_eq!(s.name, "base");
    assert_eq!(s.description, "");
    assert_eq!(s.learning, scenario::LearningSpec::default());
    let r = &s.game.robots[2];
    assert_eq!(r.slot, [0.0, 0.0]);
    let goal = &r.terms[0];
    assert_eq!(
        goal.weight, goal.terminal_weight,
        "terminal weight tied to weight"
    );
    assert_eq!(s.init[2], r.theta());
    let k = r.param_index("dynamics.accel_gain").unwrap();
    assert_eq!(r.params[k].lower, 1e-6);
    let w = &r.params[goal.weight];
    assert!(!w.learnable);
    assert_eq!((w.lower, w.upper), (1e-6, f64::INFINITY));
    assert_eq!(s.game.graph.edges(), vec![[0, 1], [1, 2]]);
}

#[test]
fn learn_init_and_bounds_per_field() {
    let s = ok(&plus(
        r#"[[objective]]
term = "collision"
weight = 0.5
terminal_weight = 2.0
radius = 0.4
learn = ["weight", "radius"]
init = { weight = 0.25, radius = 0.3 }
lower = { radius = 0.1, terminal_weight = 0.5 }
upper = 3.0

[[objective]]
term = "speed"
weight = 1.0
v_ref = -0.2
learn = true
init = 2.0
"#,
    ));
    let r = &s.game.robots[0];
    let p = |n: &str| {
        (
            r.param_index(n).unwrap(),
            &r.params[r.param_index(n).unwrap()],
        )
    };
    let (k, w) = p("collision.weight");
    assert!(w.learnable && w.value == 0.5 && s.init[0][k] == 0.25);
    assert_eq!((w.lower, w.upper), (1e-6, 3.0));
    let (k, tw) = p("collision.terminal_weight");
    assert!(!tw.learnable && tw.value == 2.0 && s.init[0][k] == 2.0);
    assert_eq!((tw.lower, tw.upper), (0.5, 3.0));
    let (k, rad) = p("collision.radius");
    assert!(rad.learnable && rad.value == 0.4 && s.init[0][k] == 0.3);
    assert_eq!((rad.lower, rad.upper), (0.1, f64::INFINITY));
    let (k, v) = p("speed.weight");
    assert!(v.learnable && s.init[0][k] == 2.0);
    let (_, vref) = p("speed.v_ref");
    assert_eq!((vref.value, vref.lower), (-0.2, f64::NEG_INFINITY));
}

#[test]
fn robot_objective_replaces_global_term_and_adds_new_ones() {
    let s = ok(&with(
        "model = \"unicycle\"\n",
        "model = \"unicycle\"\nslot = [0.5, -0.5]\n\
         objective = [ { term = \"goal\", weight = 3.0, terminal_weight = 30.0 },\n\
                       { term = \"speed\", weight = 0.2, v_ref = 0.5 } ]\n",
    ));
    let names = |i: usize| -> Vec<String> {
        s.game.robots[i]
            .terms
            .iter()
            .map(|t| t.term.name().to_string())
            .collect()
    };
    assert_eq!(names(0), ["goal", "control"]);
    assert_eq!(names(2), ["goal", "control", "speed"]);
    let r = &s.game.robots[2];
    assert_eq!(r.slot, [0.5, -0.5]);
    assert_eq!(r.params[r.terms[0].weight].value, 3.0);
    assert_eq!(r.params[r.terms[0].terminal_weight].value, 30.0);
    assert_eq!(r.params[r.param_index("speed.v_ref").unwrap()].value, 0.5);
    let r0 = &s.game.robots[0];
    assert_eq!(r0.params[r0.terms[0].weight].value, 1.0);
}

#[test]
fn dynamics_apply_to_models_that_have_them_and_robots_override_fields() {
    let text = before("").replace(
        "[graph]",
        "[dynamics]\naccel_gain = { value = 1.2, learn = true, init = 1.5, upper = 4.0 }\n\n[graph]",
    );
    let text = text.replace(
        "x0 = [2.0, 0.0, 0.0, 0.0]",
        "x0 = [2.0, 0.0, 0.0, 0.0]\ndynamics = { accel_gain = 0.8 }",
    );
    let s = ok(&text);
    let r = &s.game.robots[2];
    let k = r.param_index("dynamics.accel_gain").unwrap();
    let p = &r.params[k];
    assert_eq!((p.value, p.learnable, p.upper), (0.8, true, 4.0));
    assert_eq!(s.init[2][k], 1.5);
    assert!(s.game.robots[0].model_params.is_empty());
}

#[test]
fn graph_kinds_obstacles_waypoints_and_learning_section() {
    let text = with("kind = \"path\"", "kind = \"knn\"\nk = 1")
        .replace(
            "term = \"control\"\nweight = 0.1",
            "term = \"control\"\nweight = 0.1\nreference = [0.0, 0.0]",
        )
        .replace(
            "term = \"goal\"\nweight = 1.0",
            "term = \"goal\"\nweight = 1.0\n\n[[objective]]\nterm = \"waypoint\"\nweight = 2\n\
             points = [ { t = 5, q = [1.0, 2.0] }, { t = 10, q = [0.0, 1.0] } ]",
        )
        + "\n[[obstacles]]\ncenter = [5.0, 5.0]\nradius = 0.5\n\n[learning]\ndemos = 5\n\
           noise = 0.01\nseed = 42\nperturbation = 0.2\nlr = 0.1\niters = 7\n";
    let s = ok(&text);
    assert_eq!(s.game.graph.edges(), vec![[0, 1], [1, 2]]);
    assert_eq!(s.game.obstacles.len(), 1);
    assert_eq!(s.game.robots[1].terms[1].term.name(), "waypoint");
    let l = &s.learning;
    assert_eq!((l.demos, l.seed, l.iters), (5, 42, 7));
    assert_eq!((l.noise, l.perturbation, l.lr), (0.01, 0.2, 0.1));
    for (kind, edges) in [("complete", 3), ("ring", 3), ("star", 2)] {
        let s = ok(&with("kind = \"path\"", &format!("kind = \"{kind}\"")));
        assert_eq!(s.game.graph.edge_count(), edges, "{kind}");
    }
    let s = ok(&with(
        "kind = \"path\"",
        "kind = \"edges\"\nedges = [[0, 2], [2, 1]]",
    ));
    assert_eq!(s.game.graph.edges(), vec![[0, 2], [1, 2]]);
    let s = ok(&with("[graph]\nkind = \"path\"\n", ""));
    assert_eq!(s.game.graph.edge_count(), 3, "default graph is complete");
}

// ---------------------------------------------------------------------------------------
// Refusals: syntax, unknown keys.

#[test]
fn toml_syntax_error_names_origin_line_and_column() {
    let e = err(&with("dt = 0.1", "dt = = 0.1"));
    let line = e.to_string();
    assert!(
        line.starts_with("bad.toml: TOML syntax error at line 3, column"),
        "{line}"
    );
    assert!(!line.contains('\n'), "{line}");
    let e = err("name = \"x\"\nname = \"y\"\n");
    assert!(e.to_string().contains("line 2"), "duplicate key: {e}");
}

#[test]
fn refuses_unknown_top_level_key() {
    refused(&before("horizn = 10"), "horizn", "unknown key");
}

#[test]
fn refuses_unknown_graph_key_and_kind_specific_keys() {
    refused(
        &with("kind = \"path\"", "kind = \"path\"\nsize = 3"),
        "graph.size",
        "unknown key",
    );
    refused(
        &with("kind = \"path\"", "kind = \"path\"\nk = 2"),
        "graph.k",
        "kind = \"path\"",
    );
    refused(
        &with("kind = \"path\"", "kind = \"knn\"\nk = 1\nedges = [[0, 1]]"),
        "graph.edges",
        "unknown key",
    );
}

#[test]
fn refuses_unknown_obstacle_key() {
    refused(
        &plus("[[obstacles]]\ncenter = [0.0, 0.0]\nradius = 1.0\nheight = 2.0"),
        "obstacles[0].height",
        "expected one of: center, radius",
    );
}

#[test]
fn refuses_unknown_robot_key() {
    refused(
        &with("goal = [2.0, 1.0]", "goal = [2.0, 1.0]\nspeed = 1.0"),
        "robots[1].speed",
        "unknown key",
    );
}

#[test]
fn refuses_unknown_objective_key() {
    refused(
        &with("weight = 0.1", "weight = 0.1\nwieght = 0.2"),
        "objective[1].wieght",
        "unknown key for term `control`",
    );
}

#[test]
fn refuses_term_specific_key_on_another_term() {
    refused(
        &with("weight = 1.0", "weight = 1.0\nradius = 0.5"),
        "objective[0].radius",
        "unknown key for term `goal`",
    );
    refused(
        &plus("[[objective]]\nterm = \"obstacle\"\nweight = 1.0\nfrom_footprint = true"),
        "objective[2].from_footprint",
        "for term `obstacle`",
    );
    refused(
        &with("weight = 0.1", "weight = 0.1\nlearn = [\"radius\"]"),
        "objective[1].learn[0]",
        "not a numeric field of term `control`",
    );
    refused(
        &with(
            "weight = 1.0",
            "weight = 1.0\nlearn = true\ninit = { v_ref = 1.0 }",
        ),
        "objective[0].init.v_ref",
        "not a numeric field of term `goal`",
    );
}

#[test]
fn refuses_unknown_keys_in_nested_tables() {
    refused(
        &plus("[learning]\nrate = 0.1"),
        "learning.rate",
        "unknown key",
    );
    refused(
        &with(
            "goal = [3.0, 1.0]",
            "goal = [3.0, 1.0]\ndynamics = { accel_gain = { val = 1.0 } }",
        ),
        "robots[2].dynamics.accel_gain.val",
        "unknown key",
    );
    refused(
        &plus("[[objective]]\nterm = \"waypoint\"\nweight = 1.0\npoints = [{ t = 2, q = [0.0, 0.0], r = 1 }]"),
        "objective[2].points[0].r",
        "unknown key",
    );
}

// ---------------------------------------------------------------------------------------
// Refusals: missing keys, wrong types.

#[test]
fn refuses_missing_required_keys() {
    let missing = "missing required key";
    refused(&BASE.replacen("name = \"base\"\n", "", 1), "name", missing);
    refused(&BASE.replacen("horizon = 10\n", "", 1), "horizon", missing);
    refused(&BASE.replacen("dt = 0.1\n", "", 1), "dt", missing);
    refused(
        &with("x0 = [1.0, 0.0, 0.0, 0.0]\n", ""),
        "robots[1].x0",
        missing,
    );
    refused(&with("goal = [3.0, 1.0]\n", ""), "robots[2].goal", missing);
    refused(
        &with("model = \"unicycle\"\n", ""),
        "robots[2].model",
        missing,
    );
    refused(
        &with("term = \"control\"\n", ""),
        "objective[1].term",
        missing,
    );
    refused(&with("weight = 0.1\n", ""), "objective[1].weight", missing);
    refused(&with("kind = \"path\"\n", ""), "graph.kind", missing);
    refused(
        &with("kind = \"path\"", "kind = \"knn\""),
        "graph.k",
        missing,
    );
    refused(
        &with("kind = \"path\"", "kind = \"edges\""),
        "graph.edges",
        missing,
    );
    refused(
        &plus("[[obstacles]]\ncenter = [0.0, 0.0]"),
        "obstacles[0].radius",
        missing,
    );
    refused(
        &plus("[[objective]]\nterm = \"waypoint\"\nweight = 1.0"),
        "objective[2].points",
        missing,
    );
}

#[test]
fn refuses_missing_and_empty_robot_list() {
    let no_robots = BASE.split("[[robots]]").next().unwrap().to_string();
    refused(&no_robots, "robots", "missing required key");
    refused(&format!("robots = []\n{no_robots}"), "robots", "empty list");
}

#[test]
fn refuses_wrong_types() {
    refused(
        &with("horizon = 10", "horizon = 2.5"),
        "horizon",
        "expected an integer",
    );
    refused(
        &with("horizon = 10", "horizon = \"ten\""),
        "horizon",
        "expected an integer, got the string",
    );
    refused(
        &with("dt = 0.1", "dt = \"fast\""),
        "dt",
        "expected a number",
    );
    refused(
        &with("name = \"base\"", "name = 3"),
        "name",
        "expected a string",
    );
    refused(
        &with("x0 = [1.0, 0.0, 0.0, 0.0]", "x0 = \"origin\""),
        "robots[1].x0",
        "expected an array of 4 numbers",
    );
    refused(
        &with("x0 = [1.0, 0.0, 0.0, 0.0]", "x0 = [1.0, \"a\", 0.0, 0.0]"),
        "robots[1].x0[1]",
        "expected a number",
    );
    refused(
        &with("weight = 1.0", "weight = 1.0\nlearn = \"yes\""),
        "objective[0].learn",
        "expected true, false or a list",
    );
    refused(
        &with("kind = \"path\"", "kind = 1"),
        "graph.kind",
        "expected a string",
    );
    refused(
        &plus("[[objective]]\nterm = \"collision\"\nweight = 1.0\nfrom_footprint = 1"),
        "objective[2].from_footprint",
        "expected true or false",
    );
    refused(
        &BASE.replacen("[graph]\nkind = \"path\"\n", "graph = \"path\"\n", 1),
        "graph",
        "expected a table",
    );
    let single_robot_table =
        BASE.split("[[robots]]").next().unwrap().to_string() + "[robots]\nmodel = \"unicycle\"\n";
    refused(&single_robot_table, "robots", "expected an array of tables");
}

// ---------------------------------------------------------------------------------------
// Refusals: lengths, names, numbers.

#[test]
fn refuses_wrong_lengths() {
    refused(
        &with("x0 = [2.0, 0.0, 0.0, 0.0]", "x0 = [2.0, 0.0, 0.0]"),
        "robots[2].x0",
        "expected an array of 4 numbers (model `unicycle` has states px, py, heading, v), got 3",
    );
    refused(
        &with(
            "x0 = [0.0, 0.0, 0.0, 0.0]",
            "x0 = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]",
        ),
        "robots[0].x0",
        "got 6",
    );
    refused(
        &with("goal = [1.0, 1.0]", "goal = [1.0, 1.0, 0.0]"),
        "robots[0].goal",
        "expected an array of 2 numbers",
    );
    refused(
        &with("goal = [1.0, 1.0]", "goal = [1.0, 1.0]\nslot = [1.0]"),
        "robots[0].slot",
        "got 1",
    );
    refused(
        &plus("[[obstacles]]\ncenter = [0.0]\nradius = 1.0"),
        "obstacles[0].center",
        "expected an array of 2 numbers",
    );
    refused(
        &with("weight = 0.1", "weight = 0.1\nreference = [0.0, 9.81, 0.0]"),
        "objective[1].reference",
        "robot 0's model `double_integrator` has controls ax, ay",
    );
    refused(
        &with("kind = \"path\"", "kind = \"edges\"\nedges = [[0, 1, 2]]"),
        "graph.edges[0]",
        "expected a pair",
    );
    refused(
        &plus("[[objective]]\nterm = \"waypoint\"\nweight = 1.0\npoints = [{ t = 2, q = [0.0] }]"),
        "objective[2].points[0].q",
        "expected an array of 2 numbers",
    );
}

#[test]
fn refuses_unknown_model_term_and_graph_kind_listing_valid_names() {
    refused(
        &with("model = \"unicycle\"", "model = \"tricycle\""),
        "robots[2].model",
        "unknown model `tricycle`; expected one of: double_integrator, unicycle, burger, waffle, planar_quadrotor",
    );
    refused(
        &with("term = \"control\"", "term = \"effort\""),
        "objective[1].term",
        "expected one of: goal, goal_point, control, speed, formation, formation_distance, velocity_consensus, collision, obstacle, waypoint",
    );
    refused(
        &with("kind = \"path\"", "kind = \"grid\""),
        "graph.kind",
        "expected one of: complete, ring, path, star, knn, edges",
    );
}

#[test]
fn refuses_non_finite_numbers() {
    let nf = "expected a finite number";
    refused(
        &with("x0 = [1.0, 0.0, 0.0, 0.0]", "x0 = [1.0, nan, 0.0, 0.0]"),
        "robots[1].x0[1]",
        nf,
    );
    refused(
        &with("weight = 1.0", "weight = inf"),
        "objective[0].weight",
        nf,
    );
    refused(&with("dt = 0.1", "dt = +inf"), "dt", nf);
    refused(
        &with("goal = [1.0, 1.0]", "goal = [-inf, 1.0]"),
        "robots[0].goal[0]",
        nf,
    );
    refused(
        &plus("[[obstacles]]\ncenter = [0.0, 0.0]\nradius = nan"),
        "obstacles[0].radius",
        nf,
    );
    refused(
        &with("weight = 1.0", "weight = 1.0\nupper = nan"),
        "objective[0].upper",
        nf,
    );
    refused(
        &with("weight = 1.0", "weight = 1.0\nlower = inf"),
        "objective[0].lower",
        "or -inf",
    );
    refused(&plus("[learning]\nnoise = nan"), "learning.noise", nf);
    // `upper = inf` / `lower = -inf` spell "unbounded" and are accepted.
    let s = ok(&with(
        "weight = 1.0",
        "weight = 1.0\nupper = inf\nlower = -inf",
    ));
    let w = &s.game.robots[0].params[s.game.robots[0].terms[0].weight];
    assert_eq!((w.lower, w.upper), (f64::NEG_INFINITY, f64::INFINITY));
}

#[test]
fn refuses_zero_or_negative_where_positive_is_required() {
    refused(
        &with("dt = 0.1", "dt = 0.0"),
        "dt",
        "expected a positive number, got 0.0",
    );
    refused(
        &with("dt = 0.1", "dt = -0.1"),
        "dt",
        "expected a positive number",
    );
    refused(
        &with("horizon = 10", "horizon = 0"),
        "horizon",
        "expected an integer ≥ 1",
    );
    refused(
        &with("horizon = 10", "horizon = -5"),
        "horizon",
        "expected an integer ≥ 1",
    );
    refused(
        &plus("[[obstacles]]\ncenter = [0.0, 0.0]\nradius = 0"),
        "obstacles[0].radius",
        "expected a positive number",
    );
    refused(
        &with("weight = 0.1", "weight = 0.0"),
        "objective[1].weight",
        "outside its bounds [1e-6, inf]",
    );
    refused(
        &with("weight = 1.0", "weight = -1.0"),
        "objective[0].weight",
        "outside its bounds",
    );
    refused(
        &plus("[[objective]]\nterm = \"collision\"\nweight = 1.0\nradius = -0.5"),
        "objective[2].radius",
        "outside its bounds",
    );
    refused(
        &plus("[[objective]]\nterm = \"formation_distance\"\nweight = 1.0\ndistance = 0"),
        "objective[2].distance",
        "outside its bounds",
    );
    refused(
        &with(
            "goal = [3.0, 1.0]",
            "goal = [3.0, 1.0]\ndynamics = { accel_gain = -1.0 }",
        ),
        "robots[2].dynamics.accel_gain",
        "outside its bounds",
    );
    refused(
        &plus("[learning]\nlr = 0"),
        "learning.lr",
        "expected a positive number",
    );
    refused(
        &plus("[learning]\nnoise = -0.1"),
        "learning.noise",
        "expected a number ≥ 0",
    );
    refused(
        &plus("[learning]\ndemos = 0"),
        "learning.demos",
        "expected an integer ≥ 1",
    );
    refused(
        &plus("[learning]\nseed = -1"),
        "learning.seed",
        "non-negative integer",
    );
    // A zero weight is allowed once `lower` says so.
    ok(&with("weight = 0.1", "weight = 0.0\nlower = 0.0"));
}

// ---------------------------------------------------------------------------------------
// Refusals: graphs.

#[test]
fn refuses_disconnected_graph() {
    refused(
        &with("kind = \"path\"", "kind = \"edges\"\nedges = [[0, 1]]"),
        "graph.edges",
        "disconnected",
    );
    refused(
        &with("kind = \"path\"", "kind = \"edges\"\nedges = []"),
        "graph.edges",
        "expected a connected graph",
    );
    // Two pairs far apart: the nearest-neighbour graph with k = 1 falls apart.
    let far = with("x0 = [2.0, 0.0, 0.0, 0.0]", "x0 = [20.0, 0.0, 0.0, 0.0]")
        .replace("kind = \"path\"", "kind = \"knn\"\nk = 1")
        + "\n[[robots]]\nmodel = \"unicycle\"\nx0 = [21.0, 0.0, 0.0, 0.0]\ngoal = [0.0, 0.0]\n";
    refused(
        &far,
        "graph.k",
        "the graph is disconnected (components: [0, 1], [2, 3])",
    );
    let near = far.replace("k = 1", "k = 2");
    assert!(parse(&near).is_ok());
}

#[test]
fn refuses_self_loop_and_out_of_range_edge() {
    refused(
        &with(
            "kind = \"path\"",
            "kind = \"edges\"\nedges = [[0, 1], [2, 2]]",
        ),
        "graph.edges[1]",
        "self-loop",
    );
    refused(
        &with(
            "kind = \"path\"",
            "kind = \"edges\"\nedges = [[0, 1], [1, 3]]",
        ),
        "graph.edges[1]",
        "robot index 3 is out of range; expected 0..=2 (3 robots)",
    );
    refused(
        &with("kind = \"path\"", "kind = \"edges\"\nedges = [[0, -1]]"),
        "graph.edges[0][1]",
        "non-negative integer",
    );
    refused(
        &with("kind = \"path\"", "kind = \"knn\"\nk = 3"),
        "graph.k",
        "expected at most 2 neighbours",
    );
    refused(
        &with("kind = \"path\"", "kind = \"knn\"\nk = 0"),
        "graph.k",
        "≥ 1",
    );
}

// ---------------------------------------------------------------------------------------
// Refusals: parameters, dynamics and term data.

#[test]
fn refuses_dynamics_parameter_no_model_has() {
    refused(
        &with("[graph]", "[dynamics]\nmass = 1.2\n\n[graph]"),
        "dynamics.mass",
        "no robot's model has a dynamics parameter `mass`; the models here have: accel_gain",
    );
    refused(
        &with(
            "goal = [1.0, 1.0]",
            "goal = [1.0, 1.0]\ndynamics = { accel_gain = 2.0 }",
        ),
        "robots[0].dynamics.accel_gain",
        "model `double_integrator` has no dynamics parameter `accel_gain`; its parameters: none",
    );
    refused(
        &with(
            "goal = [3.0, 1.0]",
            "goal = [3.0, 1.0]\ndynamics = { accel_gain = \"big\" }",
        ),
        "robots[2].dynamics.accel_gain",
        "expected a number or a table",
    );
}

#[test]
fn refuses_init_outside_bounds_or_for_fixed_fields() {
    refused(
        &with("weight = 1.0", "weight = 1.0\nlearn = true\ninit = -2.0"),
        "objective[0].init",
        "outside its bounds",
    );
    refused(
        &with(
            "weight = 1.0",
            "weight = 1.0\nlearn = true\nupper = 5.0\ninit = 6.0",
        ),
        "objective[0].init",
        "initial guess 6.0 of `goal.weight` is outside its bounds [1e-6, 5.0]",
    );
    refused(
        &with("weight = 1.0", "weight = 1.0\ninit = 2.0"),
        "objective[0].init",
        "not learned",
    );
    refused(
        &plus("[[objective]]\nterm = \"collision\"\nweight = 1.0\nlearn = true\ninit = { radius = 0.2 }"),
        "objective[2].init.radius",
        "not learned",
    );
    refused(
        &with(
            "[graph]",
            "[dynamics]\naccel_gain = { learn = true, init = 20.0, upper = 10.0 }\n\n[graph]",
        ),
        "dynamics.accel_gain.init",
        "outside its bounds",
    );
    refused(
        &with(
            "[graph]",
            "[dynamics]\naccel_gain = { init = 2.0 }\n\n[graph]",
        ),
        "dynamics.accel_gain.init",
        "not learned",
    );
    refused(
        &with("weight = 1.0", "weight = 1.0\nlower = 2.0\nupper = 1.5"),
        "objective[0].upper",
        "below its lower bound",
    );
    refused(
        &with("weight = 1.0", "weight = 1.0\nupper = 0.5"),
        "objective[0].weight",
        "outside its bounds [1e-6, 0.5]",
    );
}

#[test]
fn refuses_terminal_weight_misuse() {
    refused(
        &with("weight = 0.1", "weight = 0.1\nterminal_weight = 1.0"),
        "objective[1].terminal_weight",
        "no terminal cost",
    );
    refused(
        &with(
            "weight = 1.0",
            "weight = 1.0\nlearn = [\"terminal_weight\"]",
        ),
        "objective[0].learn[0]",
        "tied to weight",
    );
}

#[test]
fn refuses_bad_waypoints() {
    let wp = |points: &str| {
        plus(&format!(
            "[[objective]]\nterm = \"waypoint\"\nweight = 1.0\npoints = {points}"
        ))
    };
    refused(
        &wp("[{ t = 11, q = [0.0, 0.0] }]"),
        "objective[2].points[0].t",
        "expected a time step in 1..=10",
    );
    refused(
        &wp("[{ t = 0, q = [0.0, 0.0] }]"),
        "objective[2].points[0].t",
        "1..=10",
    );
    refused(
        &wp("[{ t = 2.5, q = [0.0, 0.0] }]"),
        "objective[2].points[0].t",
        "expected an integer",
    );
    refused(&wp("[]"), "objective[2].points", "at least one waypoint");
    refused(
        &wp("[[3, 1.0, 2.0]]"),
        "objective[2].points[0]",
        "expected a table",
    );
}

#[test]
fn refuses_duplicate_term_in_one_list() {
    refused(
        &plus("[[objective]]\nterm = \"goal\"\nweight = 2.0"),
        "objective[2].term",
        "already given at objective[0]",
    );
    refused(
        &with(
            "model = \"unicycle\"\n",
            "model = \"unicycle\"\nobjective = [{ term = \"speed\", weight = 1.0 }, { term = \"speed\", weight = 2.0 }]\n",
        ),
        "robots[2].objective[1].term",
        "already given at robots[2].objective[0]",
    );
}

#[test]
fn robot_objective_errors_name_the_robot_entry() {
    refused(
        &with(
            "model = \"unicycle\"\n",
            "model = \"unicycle\"\nobjective = [{ term = \"goal\", weight = 1.0, radius = 2.0 }]\n",
        ),
        "robots[2].objective[0].radius",
        "unknown key for term `goal`",
    );
    refused(
        &with(
            "model = \"unicycle\"\n",
            "model = \"unicycle\"\nobjective = [{ term = \"control\", weight = 1.0, reference = [1.0] }]\n",
        ),
        "robots[2].objective[0].reference",
        "robot 2's model `unicycle` has controls a, omega",
    );
}

// ---------------------------------------------------------------------------------------
// Robustness.

#[test]
fn never_panics_on_truncated_or_mutated_files() {
    let mut texts: Vec<String> = scenario::builtins()
        .iter()
        .map(|(_, t)| t.to_string())
        .collect();
    texts.push(BASE.to_string());
    let mut refusals = 0;
    for text in &texts {
        for (i, _) in text.char_indices().step_by(3) {
            if parse(&text[..i]).is_err() {
                refusals += 1;
            }
        }
    }
    for (i, c) in BASE.char_indices() {
        for sub in ["0", "-", "]", "\"", "x", "nan", "[", "{"] {
            let mut t = BASE.to_string();
            t.replace_range(i..i + c.len_utf8(), sub);
            let _ = parse(&t);
        }
    }
    assert!(refusals > 100);
}

#[test]
fn documented_example_parses_as_described() {
    let doc = include_str!("../../../docs/scenario-format.md");
    let start = doc.find("```toml\n").expect("an example") + "```toml\n".len();
    let text = &doc[start..start + doc[start..].find("```").unwrap()];
    let s = scenario::parse(text, "docs/scenario-format.md").unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(s.game.robots.len(), 2);
    let r = &s.game.robots[1];
    let k = r.param_index("dynamics.accel_gain").unwrap();
    assert_eq!(
        (r.params[k].value, r.params[k].learnable, s.init[1][k]),
        (0.8, true, 1.5)
    );
    assert_eq!(r.params[r.terms[0].weight].value, 2.0);
    assert!(
        !r.params[r.terms[0].weight].learnable,
        "replaced entry does not learn"
    );
    let c = r.param_index("collision.radius").unwrap();
    assert_eq!((r.params[c].lower, s.init[1][c]), (0.2, 0.4));
    assert_eq!(s.learning.seed, 7);
}

// ---------------------------------------------------------------------------------------
// [generalize] and the learning keys.

#[test]
fn generalize_scene_replaces_robots_and_keeps_the_objective() {
    let s = ok(&plus(
        r#"[generalize]
description = "four robots"

[[generalize.robots]]
model = "double_integrator"
x0 = [0.0, 0.0, 0.0, 0.0]
goal = [1.0, 1.0]

[[generalize.robots]]
model = "double_integrator"
x0 = [1.0, 0.0, 0.0, 0.0]
goal = [2.0, 1.0]

[[generalize.robots]]
model = "double_integrator"
x0 = [2.0, 0.0, 0.0, 0.0]
goal = [3.0, 1.0]

[[generalize.robots]]
model = "unicycle"
x0 = [3.0, 0.0, 0.0, 0.0]
goal = [4.0, 1.0]
"#,
    ));
    let g = s.generalize.expect("a [generalize] scene");
    assert_eq!(g.description, "four robots");
    assert_eq!(g.game.robots.len(), 4);
    assert_eq!(g.game.horizon, s.game.horizon);
    let names = |r: &d3g::Robot| r.params.iter().map(|p| p.name.clone()).collect::<Vec<_>>();
    assert_eq!(names(&g.game.robots[3]), names(&s.game.robots[2]));
    // Learned values carry over by model: mean over the training robots of that model.
    let mut learned = s.game.thetas();
    learned[0][0] = 2.0;
    learned[1][0] = 4.0;
    let mut trained = s.game.clone();
    for r in &mut trained.robots {
        r.params[0].learnable = true;
    }
    let t = scenario::transfer(&trained, &learned, &g.game).unwrap();
    assert_eq!(t[0][0], 3.0);
    assert_eq!(t[2][0], 3.0);
    assert_eq!(t[3][0], learned[2][0]);
}

#[test]
fn generalize_errors_name_the_generalize_key() {
    refused(
        &plus("[generalize]\nobjective = []\n"),
        "generalize.objective",
        "unknown key in [generalize]",
    );
    refused(
        &plus(
            "[generalize]\n[[generalize.robots]]\nmodel = \"double_integrator\"\nx0 = [0.0]\ngoal = [1.0, 1.0]\n",
        ),
        "generalize.robots[0].x0",
        "4",
    );
    let trained = ok(BASE);
    let other = ok(&with("model = \"unicycle\"", "model = \"burger\""));
    let e = scenario::transfer(&trained.game, &trained.game.thetas(), &other.game).unwrap_err();
    assert!(e.contains("burger"), "{e}");
}

#[test]
fn learning_keys_are_parsed_and_bad_names_refused() {
    let s = ok(&plus(
        "[learning]\noptimizer = \"gauss-newton\"\ngrad = \"local\"\nsolver = \"newton\"\ncold_solver = \"best-response\"\nsweep = \"colored\"\n",
    ));
    assert_eq!(s.learning.optimizer, d3g::learn::OptimizerKind::GaussNewton);
    assert_eq!(
        s.learning.cold_solver,
        d3g::forward::SolverKind::BestResponse
    );
    assert_eq!(s.learning.sweep, d3g::forward::Sweep::Colored);
    refused(
        &plus("[learning]\noptimizer = \"bfgs\"\n"),
        "learning.optimizer",
        "gauss-newton",
    );
    refused(
        &plus("[learning]\nsweep = \"random\"\n"),
        "learning.sweep",
        "colored",
    );
}
