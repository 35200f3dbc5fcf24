//! JSON: one document with the scenario name, the robots' layouts and every demonstration.

use crate::plural;
use d3g::demo::Demo;
use d3g::{Game, Trajectory};
use serde_json::{json, Value};

pub(crate) fn to_json(scenario: &str, game: &Game, demos: &[Demo]) -> Value {
    json!({
        "format": "d3g-demonstrations",
        "version": 1,
        "scenario": scenario,
        "horizon": game.horizon,
        "dt": game.dt,
        "robots": game.robots.iter().map(|r| json!({
            "model": r.model.name(),
            "states": r.model.state_names(),
            "controls": r.model.control_names(),
        })).collect::<Vec<_>>(),
        "demos": demos.iter().map(|d| json!({
            "robots": d.robots.iter().map(|tr| json!({
                "states": tr.states,
                "controls": tr.controls,
            })).collect::<Vec<_>>(),
        })).collect::<Vec<_>>(),
    })
}

pub(crate) fn json_kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

pub(crate) fn json_array<'a>(
    v: &'a Value,
    path: &str,
    what: &str,
) -> Result<&'a Vec<Value>, String> {
    v.as_array()
        .ok_or_else(|| format!("{path}: expected {what}, got {}", json_kind(v)))
}

/// An array of `len` rows of `width` finite numbers each, at `path`.
pub(crate) fn json_matrix(
    v: &Value,
    path: &str,
    len: usize,
    len_why: &str,
    width: usize,
    names: &[&str],
    what: &str,
) -> Result<Vec<Vec<f64>>, String> {
    let rows = json_array(v, path, &format!("an array of {len} {what} vectors"))?;
    if rows.len() != len {
        return Err(format!(
            "{path}: {} entries, expected {len} ({len_why})",
            rows.len()
        ));
    }
    rows.iter()
        .enumerate()
        .map(|(t, row)| {
            let p = format!("{path}[{t}]");
            let cells = json_array(
                row,
                &p,
                &format!("an array of {width} numbers ({})", names.join(", ")),
            )?;
            if cells.len() != width {
                return Err(format!(
                    "{p}: {} numbers, expected {width} ({})",
                    cells.len(),
                    names.join(", ")
                ));
            }
            cells
                .iter()
                .enumerate()
                .map(|(k, c)| match c.as_f64() {
                    Some(x) if x.is_finite() => Ok(x),
                    _ => Err(format!(
                        "{p}[{k}] (`{}`): expected a finite number, got {}",
                        names[k],
                        json_kind(c)
                    )),
                })
                .collect()
        })
        .collect()
}

pub(crate) fn read_json(text: &str, game: &Game) -> Result<Vec<Demo>, String> {
    let m = game.robots.len();
    let horizon = game.horizon;
    let root: Value = serde_json::from_str(text).map_err(|e| format!("malformed JSON: {e}"))?;
    let obj = root.as_object().ok_or_else(|| {
        format!(
            "expected a JSON object with a `demos` array, got {}",
            json_kind(&root)
        )
    })?;
    if let Some(h) = obj.get("horizon") {
        if h.as_u64() != Some(horizon as u64) {
            return Err(format!(
                "horizon: {h}, expected {horizon} (the scenario's horizon)"
            ));
        }
    }
    if let Some(dt) = obj.get("dt") {
        // The same step as the scenario's up to rounding of a written decimal.
        let same = dt
            .as_f64()
            .is_some_and(|v| (v - game.dt).abs() <= 1e-9 * game.dt.abs().max(1.0));
        if !same {
            return Err(format!(
                "dt: {dt}, expected {} (the scenario's step length dt)",
                game.dt
            ));
        }
    }
    if let Some(meta) = obj.get("robots") {
        let meta = json_array(meta, "robots", "an array of robot descriptions")?;
        if meta.len() != m {
            return Err(format!(
                "robots: {}, the scenario has {}",
                plural(meta.len(), "robot", "robots"),
                plural(m, "robot", "robots")
            ));
        }
        for (i, (r, robot)) in meta.iter().zip(&game.robots).enumerate() {
            for (key, names) in [
                ("states", robot.model.state_names()),
                ("controls", robot.model.control_names()),
            ] {
                if let Some(v) = r.get(key) {
                    let given: Option<Vec<&str>> = v
                        .as_array()
                        .and_then(|a| a.iter().map(Value::as_str).collect());
                    if given.as_deref() != Some(names) {
                        return Err(format!(
                            "robots[{i}].{key}: {v}, expected {:?} (robot {i}'s model `{}`)",
                            names,
                            robot.model.name()
                        ));
                    }
                }
            }
        }
    }
    let list = obj
        .get("demos")
        .ok_or_else(|| "missing key `demos` (an array of demonstrations)".to_string())?;
    let list = json_array(list, "demos", "an array of demonstrations")?;
    let mut demos = Vec::with_capacity(list.len());
    for (d, dv) in list.iter().enumerate() {
        let robots = dv
            .get("robots")
            .ok_or_else(|| format!("demos[{d}]: missing key `robots`"))?;
        let robots = json_array(robots, &format!("demos[{d}].robots"), "an array of robots")?;
        if robots.len() != m {
            return Err(format!(
                "demos[{d}].robots: {}, the scenario has {}",
                plural(robots.len(), "robot", "robots"),
                plural(m, "robot", "robots")
            ));
        }
        let mut demo = Demo {
            robots: Vec::with_capacity(m),
        };
        for (i, (rv, robot)) in robots.iter().zip(&game.robots).enumerate() {
            let p = format!("demos[{d}].robots[{i}]");
            let get = |key: &str| {
                rv.get(key)
                    .ok_or_else(|| format!("{p}: missing key `{key}`"))
            };
            let (sn, cn) = (robot.model.state_names(), robot.model.control_names());
            let states = json_matrix(
                get("states")?,
                &format!("{p}.states"),
                horizon + 1,
                &format!("t = 0..={horizon}, the scenario's horizon T = {horizon}"),
                sn.len(),
                sn,
                "state",
            )?;
            let controls = json_matrix(
                get("controls")?,
                &format!("{p}.controls"),
                horizon,
                &format!(
                    "t = 0..={}, one fewer than the states",
                    horizon.saturating_sub(1)
                ),
                cn.len(),
                cn,
                "control",
            )?;
            demo.robots.push(Trajectory { states, controls });
        }
        demos.push(demo);
    }
    Ok(demos)
}
