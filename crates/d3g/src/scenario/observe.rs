//! `[learning] observe = { … }` (the observation model of the demonstrations) and
//! `[learning] unknown_x0 = [ … ]` (initial-state components learned per demonstration):
//! parsed here, checked against the game's models once the game is built.

use super::values::{
    as_array, as_bool, as_f64, as_nonnegative, as_str, as_table, as_usize, Ctx, Res, Tab,
};
use super::ScenarioError;
use crate::game::Game;
use crate::learn::InitialStates;
use crate::observe::Observation;
use toml::Value;

/// Keys an `observe` table takes.
pub const OBSERVE_KEYS: &[&str] = &[
    "states", "controls", "noise", "weights", "missing", "until", "seed",
];

/// Parses the `observe` table at key path `path` (values only; names are checked by
/// [`check`]).
pub(super) fn parse_observe(ctx: &Ctx, path: &str, v: &Value) -> Res<Observation> {
    let table = as_table(ctx, path, v, "a table, e.g. { states = [\"px\", \"py\"] }")?;
    let tab = Tab { ctx, path, table };
    tab.check_keys(OBSERVE_KEYS, &format!(" in {path}"))?;
    let d = Observation::default();
    Ok(Observation {
        states: tab.opt("states", names)?,
        controls: tab.opt("controls", as_bool)?.unwrap_or(d.controls),
        noise: tab.opt("noise", per_component)?.unwrap_or_default(),
        weights: tab.opt("weights", per_component)?.unwrap_or_default(),
        missing: tab.opt("missing", as_nonnegative)?.unwrap_or(d.missing),
        until: tab
            .opt("until", |c, k, v| {
                as_array(c, k, v, "an array of steps, one per robot")?
                    .iter()
                    .enumerate()
                    .map(|(i, x)| as_usize(c, &format!("{k}[{i}]"), x))
                    .collect()
            })?
            .unwrap_or_default(),
        seed: tab.opt("seed", as_usize)?.map_or(d.seed, |s| s as u64),
    })
}

/// An array of component names.
pub(super) fn names(ctx: &Ctx, key: &str, v: &Value) -> Res<Vec<String>> {
    as_array(
        ctx,
        key,
        v,
        "an array of component names, e.g. [\"px\", \"py\"]",
    )?
    .iter()
    .enumerate()
    .map(|(i, x)| as_str(ctx, &format!("{key}[{i}]"), x).map(str::to_string))
    .collect()
}

/// A table of numbers by component name, e.g. `{ px = 0.05, py = 0.05 }`.
fn per_component(ctx: &Ctx, key: &str, v: &Value) -> Res<Vec<(String, f64)>> {
    as_table(
        ctx,
        key,
        v,
        "a table of numbers by component, e.g. { px = 0.05 }",
    )?
    .iter()
    .map(|(n, x)| Ok((n.clone(), as_f64(ctx, &format!("{key}.{n}"), x)?)))
    .collect()
}

/// Checks the observation's names and values and the `unknown_x0` names against the
/// game's models; errors name `learning.observe.<key>` or `learning.unknown_x0`.
pub(super) fn check(
    ctx: &Ctx,
    game: &Game,
    observe: &Observation,
    unknown_x0: &[String],
) -> Res<()> {
    observe
        .check(game)
        .map_err(|e| ctx.error(&format!("learning.observe.{}", e.key), e.message))?;
    InitialStates::resolve(game, unknown_x0, 1)
        .map(|_| ())
        .map_err(|e| ctx.error("learning.unknown_x0", e))
}

/// An observation model given as an inline TOML table (the CLI's `--observe`, e.g.
/// `{ states = ["px", "py"], missing = 0.2 }`), checked against `game`. `origin` names
/// where it came from in errors (e.g. `--observe`).
pub fn parse_observation(
    text: &str,
    origin: &str,
    game: &Game,
) -> Result<Observation, ScenarioError> {
    let ctx = Ctx { origin };
    let doc = format!("observe = {text}");
    let root: toml::Table = doc.parse().map_err(|e| ctx.syntax(&doc, &e))?;
    let v = root
        .get("observe")
        .ok_or_else(|| ctx.error("observe", "expected an inline table"))?;
    let obs = parse_observe(&ctx, "observe", v)?;
    obs.check(game)
        .map_err(|e| ctx.error(&format!("observe.{}", e.key), e.message))?;
    Ok(obs)
}

/// The observation as an inline TOML table that [`parse_observation`] reads back (what
/// a robot process is given with `--observe`).
pub fn observation_toml(o: &Observation) -> String {
    let mut t = toml::Table::new();
    let per = |list: &[(String, f64)]| {
        Value::Table(
            list.iter()
                .map(|(n, v)| (n.clone(), Value::Float(*v)))
                .collect(),
        )
    };
    if let Some(s) = &o.states {
        t.insert(
            "states".into(),
            Value::Array(s.iter().cloned().map(Value::String).collect()),
        );
    }
    t.insert("controls".into(), Value::Boolean(o.controls));
    t.insert("noise".into(), per(&o.noise));
    t.insert("weights".into(), per(&o.weights));
    t.insert("missing".into(), Value::Float(o.missing));
    if !o.until.is_empty() {
        t.insert(
            "until".into(),
            Value::Array(o.until.iter().map(|&u| Value::Integer(u as i64)).collect()),
        );
    }
    t.insert("seed".into(), Value::Integer(o.seed as i64));
    Value::Table(t).to_string()
}

/// Initial-state component names given as a comma-separated list (the CLI's
/// `--unknown-x0 v,heading`), checked against `game`.
pub fn parse_unknown_x0(
    text: &str,
    origin: &str,
    game: &Game,
) -> Result<Vec<String>, ScenarioError> {
    let names: Vec<String> = text
        .split(',')
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .collect();
    InitialStates::resolve(game, &names, 1).map_err(|e| ScenarioError {
        origin: origin.to_string(),
        key: "unknown_x0".into(),
        message: e,
    })?;
    Ok(names)
}
