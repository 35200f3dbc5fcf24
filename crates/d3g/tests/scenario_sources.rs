//! Parameter identity in the built-in scenarios: every value read from the file names the
//! key it was read from, and the learned scenario (`scenario::rewrite`) writes learned
//! values back where they parse to exactly those values, robot by robot.

use d3g::game::{ParamId, ParamSource};
use d3g::scenario::{self, Scenario};
use d3g::Game;
use toml::Value;

fn builtins() -> Vec<(&'static str, Scenario)> {
    scenario::builtins()
        .into_iter()
        .map(|(name, text)| {
            let sc = scenario::parse(text, name).unwrap_or_else(|e| panic!("{name}: {e}"));
            (name, sc)
        })
        .collect()
}

/// The value at a key path (`robots[2].objective[1].weight`) of a parsed TOML table.
fn lookup<'a>(root: &'a toml::Table, key: &str) -> Option<&'a Value> {
    let mut segments = key.split('.');
    let first = segments.next()?;
    let mut at = step(root, first)?;
    for seg in segments {
        at = step(at.as_table()?, seg)?;
    }
    Some(at)
}

fn step<'a>(t: &'a toml::Table, seg: &str) -> Option<&'a Value> {
    match seg.split_once('[') {
        Some((name, k)) => {
            let k: usize = k.strip_suffix(']')?.parse().ok()?;
            t.get(name)?.as_array()?.get(k)
        }
        None => t.get(seg),
    }
}

fn number(v: &Value) -> Option<f64> {
    v.as_float().or_else(|| v.as_integer().map(|i| i as f64))
}

/// Every parameter of `game` with a key reads its value at that key of `root`; every
/// learnable one has a key.
fn check_sources(name: &str, root: &toml::Table, game: &Game, learnable_need_key: bool) {
    for (i, r) in game.robots.iter().enumerate() {
        for p in &r.params {
            let what = format!("{name}: robot {i}'s {}", p.name);
            match &p.source {
                ParamSource::Default => {
                    assert!(
                        !(learnable_need_key && p.learnable),
                        "{what} is learned but has no source key"
                    );
                }
                ParamSource::Global(key) | ParamSource::Robot(key) => {
                    let v = lookup(root, key).unwrap_or_else(|| panic!("{what}: no key {key}"));
                    assert_eq!(number(v), Some(p.value), "{what} at {key}");
                    let own = key.starts_with(&format!("robots[{i}]."))
                        || key.starts_with(&format!("generalize.robots[{i}]."));
                    match p.source {
                        ParamSource::Robot(_) => assert!(own, "{what}: {key} is not its own"),
                        _ => assert!(!key.contains("robots["), "{what}: {key} is not global"),
                    }
                }
            }
            match &p.id {
                ParamId::Dynamics(n) => assert_eq!(p.name, format!("dynamics.{n}")),
                ParamId::Term {
                    term,
                    nth: 0,
                    field,
                } => {
                    assert_eq!(p.name, format!("{term}.{field}"))
                }
                ParamId::Term { .. } => {}
            }
        }
    }
}

#[test]
fn every_learnable_parameter_of_every_builtin_has_a_source_key_in_its_text() {
    for (name, sc) in builtins() {
        let root: toml::Table = sc.text().parse().unwrap();
        check_sources(name, &root, &sc.game, true);
        let learnable = sc.game.robots.iter().flat_map(|r| &r.params);
        assert!(learnable.filter(|p| p.learnable).count() > 0, "{name}");
        if let Some(g) = &sc.generalize {
            check_sources(&format!("{name} [generalize]"), &root, &g.game, false);
        }
    }
}

#[test]
fn the_text_is_the_builtin_text() {
    for ((name, text), (_, sc)) in scenario::builtins().into_iter().zip(builtins()) {
        assert_eq!(sc.text(), text, "{name}");
    }
}

#[test]
fn rewritten_builtins_parse_back_with_exactly_the_learned_values() {
    for (name, sc) in builtins() {
        // Perturbed per robot and per parameter, so a value written to the wrong robot or
        // the wrong field shows.
        let learned: Vec<Vec<f64>> = sc
            .game
            .robots
            .iter()
            .enumerate()
            .map(|(i, r)| {
                r.params
                    .iter()
                    .enumerate()
                    .map(|(k, p)| {
                        if p.learnable {
                            (p.value * (1.07 + 0.013 * i as f64) + 0.0017 * k as f64)
                                .clamp(p.lower, p.upper)
                        } else {
                            p.value
                        }
                    })
                    .collect()
            })
            .collect();
        let text = scenario::rewrite(&sc, &learned, "# learned\n");
        let back = scenario::parse(&text, "learned.toml")
            .unwrap_or_else(|e| panic!("{name}: the rewrite does not parse: {e}\n{text}"));
        assert_eq!(back.name, format!("{}-learned", sc.name));
        assert_eq!(back.game.robots.len(), sc.game.robots.len(), "{name}");
        for (i, (a, b)) in sc.game.robots.iter().zip(&back.game.robots).enumerate() {
            assert_eq!(b.theta(), learned[i], "{name}: robot {i}");
            let shape = |r: &d3g::Robot| {
                r.params
                    .iter()
                    .map(|p| (p.name.clone(), p.id.clone(), p.learnable, p.lower, p.upper))
                    .collect::<Vec<_>>()
            };
            assert_eq!(shape(a), shape(b), "{name}: robot {i}");
        }
        // The new scene and the learning set-up are untouched.
        assert_eq!(back.learning, sc.learning, "{name}");
        assert_eq!(back.generalize.is_some(), sc.generalize.is_some(), "{name}");
        assert!(!text.contains("no key in this scenario"), "{name}");
    }
}

#[test]
fn transfer_matches_by_identity_not_by_display_name() {
    // Relabel the display names of the training game: the transfer is unchanged.
    let sc = scenario::builtin("formation-hetero").unwrap().unwrap();
    let g = sc.generalize.as_ref().expect("a [generalize] scene");
    let learned: Vec<Vec<f64>> = sc
        .game
        .robots
        .iter()
        .map(|r| r.params.iter().map(|p| p.value * 1.5).collect())
        .collect();
    let want = scenario::transfer(&sc.game, &learned, &g.game).unwrap();
    let mut renamed = sc.game.clone();
    for r in &mut renamed.robots {
        for p in &mut r.params {
            p.name = format!("x-{}", p.name);
        }
    }
    assert_eq!(
        scenario::transfer(&renamed, &learned, &g.game).unwrap(),
        want
    );
    // And something was carried over.
    assert!(want
        .iter()
        .zip(&g.game.robots)
        .any(|(t, r)| t.iter().zip(&r.params).any(|(v, p)| *v != p.value)));
}

/// The planar quadrotor's gravity and arm are parameters like its mass: a scenario sets
/// them (the paper authors' g = 10, arm 0.1) or learns them, and one step uses them.
#[test]
fn quadrotor_gravity_and_arm_are_dynamics_parameters() {
    let text = r#"
name = "quad-g10"
horizon = 3
dt = 0.1
[graph]
kind = "complete"
[dynamics]
gravity = 10.0
arm = { value = 0.1, learn = true, init = 0.2, lower = 0.01, upper = 1.0 }
[[objective]]
term = "goal"
weight = 1.0
[[robots]]
model = "planar_quadrotor"
x0 = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
goal = [0.0, 1.0]
"#;
    let sc = scenario::parse(text, "quad-g10.toml").expect("parses");
    let r = &sc.game.robots[0];
    let value = |name: &str| r.params[r.param_index(name).expect(name)].clone();
    assert_eq!(value("dynamics.gravity").value, 10.0);
    assert_eq!(
        value("dynamics.gravity").source,
        ParamSource::Global("dynamics.gravity".into())
    );
    assert!(value("dynamics.arm").learnable);
    assert_eq!(value("dynamics.mass").value, 1.0);
    let p: Vec<f64> = r.model_params.iter().map(|&k| r.params[k].value).collect();
    // f1 − f2 = 1 N: ω⁺ = dt·arm/J = 0.1·arm/0.1 = arm; gravity alone acts on vy.
    let mut out = vec![0.0; 6];
    r.model.step_f64(&r.x0, &[1.0, 0.0], &p, 0.1, &mut out);
    let arm = value("dynamics.arm").value;
    assert!((out[5] - arm).abs() < 1e-15, "ω⁺ = {}", out[5]);
    assert!(
        (out[3] - 0.1 * (1.0 - 10.0)).abs() < 1e-15,
        "vy⁺ = {}",
        out[3]
    );
    let defaults = d3g::model::builtin("planar_quadrotor")
        .unwrap()
        .default_params();
    assert_eq!(defaults, vec![1.0, 0.1, 9.81, 0.25]);
}
