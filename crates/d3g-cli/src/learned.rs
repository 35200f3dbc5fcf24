//! `learned.toml`: the scenario file with the learned parameter values written in.
//!
//! The original scenario text is edited with `toml_edit`, so its comments and layout stay.
//! Every robot gets its learned values as its own true values: a learned dynamics parameter
//! goes to `robots[i].dynamics`, a learned term field to the robot's own objective entry for
//! that term (a copy of the global `[[objective]]` entry is added to the robot when it has
//! none, which replaces the global one for this robot). The result is parsed back and
//! compared with the learned values before it is used.

use d3g::Game;
use toml_edit::{value, ArrayOfTables, DocumentMut, InlineTable, Item, Table, TableLike, Value};

/// Sets a number in place, keeping the value's comments and spacing.
fn set_number(item: &mut Item, v: f64) {
    match item.as_value_mut() {
        Some(old) => {
            let decor = old.decor().clone();
            *old = Value::from(v);
            *old.decor_mut() = decor;
        }
        None => *item = value(v),
    }
}

fn set_key(t: &mut dyn TableLike, key: &str, v: f64) {
    match t.get_mut(key) {
        Some(item) => set_number(item, v),
        None => {
            t.insert(key, value(v));
        }
    }
}

fn set_dynamics(robot: &mut dyn TableLike, name: &str, v: f64) -> Result<(), String> {
    match robot.get_mut("dynamics") {
        Some(item) => {
            let t = item
                .as_table_like_mut()
                .ok_or("`dynamics` of a robot is not a table")?;
            match t.get_mut(name) {
                Some(p) if p.is_table_like() => {
                    let pt = p.as_table_like_mut().expect("table-like");
                    set_key(pt, "value", v);
                }
                Some(p) => set_number(p, v),
                None => {
                    t.insert(name, value(v));
                }
            }
        }
        None => {
            let mut t = InlineTable::new();
            t.insert(name, Value::from(v));
            robot.insert("dynamics", Item::Value(Value::InlineTable(t)));
        }
    }
    Ok(())
}

fn term_of(t: &dyn TableLike) -> Option<&str> {
    t.get("term").and_then(Item::as_str)
}

/// A copy of a table without its document position (so it is written where it is put).
fn fresh(t: &dyn TableLike) -> Table {
    let mut out = Table::new();
    for (k, v) in t.iter() {
        out.insert(k, v.clone());
    }
    out
}

fn set_objective(
    robot: &mut dyn TableLike,
    inline_robot: bool,
    globals: &[Table],
    term: &str,
    field: &str,
    v: f64,
) -> Result<(), String> {
    // The robot's own entry for this term, if any.
    if let Some(list) = robot.get_mut("objective") {
        let entries: Vec<&mut dyn TableLike> = match list {
            Item::ArrayOfTables(a) => a.iter_mut().map(|t| t as &mut dyn TableLike).collect(),
            Item::Value(Value::Array(a)) => a
                .iter_mut()
                .filter_map(|e| e.as_inline_table_mut().map(|t| t as &mut dyn TableLike))
                .collect(),
            _ => return Err("`objective` of a robot is not an array of tables".into()),
        };
        if let Some(e) = entries.into_iter().find(|e| term_of(&**e) == Some(term)) {
            set_key(e, field, v);
            return Ok(());
        }
    }
    // Otherwise a copy of the global entry, added to the robot's list.
    let global = globals
        .iter()
        .find(|g| term_of(*g) == Some(term))
        .ok_or_else(|| format!("no objective entry for term `{term}`"))?;
    let mut entry = fresh(global);
    set_key(&mut entry, field, v);
    match robot.get_mut("objective") {
        Some(Item::ArrayOfTables(a)) => a.push(entry),
        Some(Item::Value(Value::Array(a))) => a.push(entry.into_inline_table()),
        Some(_) => return Err("`objective` of a robot is not an array of tables".into()),
        None if inline_robot => {
            let mut a = toml_edit::Array::new();
            a.push(entry.into_inline_table());
            robot.insert("objective", Item::Value(Value::Array(a)));
        }
        None => {
            let mut a = ArrayOfTables::new();
            a.push(entry);
            robot.insert("objective", Item::ArrayOfTables(a));
        }
    }
    Ok(())
}

/// The scenario text `original` (of `game`, name `name`) with every robot's learnable
/// parameters set to `learned`, renamed `<name>-learned`, with `header` (comment lines) on
/// top. Checked by parsing it back.
pub fn rewrite(
    original: &str,
    name: &str,
    game: &Game,
    learned: &[Vec<f64>],
    header: &str,
) -> Result<String, String> {
    let mut doc: DocumentMut = original
        .parse()
        .map_err(|e| format!("the scenario text does not parse: {e}"))?;
    if let Some(item) = doc.get_mut("name") {
        if let Some(old) = item.as_value_mut() {
            let decor = old.decor().clone();
            *old = Value::from(format!("{name}-learned"));
            *old.decor_mut() = decor;
        }
    }
    let globals: Vec<Table> = match doc.get("objective") {
        Some(Item::ArrayOfTables(a)) => a.iter().map(|t| fresh(t)).collect(),
        Some(Item::Value(Value::Array(a))) => a
            .iter()
            .filter_map(Value::as_inline_table)
            .map(|t| fresh(t))
            .collect(),
        _ => Vec::new(),
    };
    let robots: Vec<(&mut dyn TableLike, bool)> = match doc.get_mut("robots") {
        Some(Item::ArrayOfTables(a)) => a
            .iter_mut()
            .map(|t| (t as &mut dyn TableLike, false))
            .collect(),
        Some(Item::Value(Value::Array(a))) => a
            .iter_mut()
            .filter_map(|v| {
                v.as_inline_table_mut()
                    .map(|t| (t as &mut dyn TableLike, true))
            })
            .collect(),
        _ => return Err("no `robots` array".into()),
    };
    if robots.len() != game.robots.len() {
        return Err(format!(
            "the text has {} robots, the game {}",
            robots.len(),
            game.robots.len()
        ));
    }
    for (i, (robot, inline)) in robots.into_iter().enumerate() {
        for (k, p) in game.robots[i].params.iter().enumerate() {
            if !p.learnable {
                continue;
            }
            let v = learned[i][k];
            let (prefix, field) = p
                .name
                .split_once('.')
                .ok_or_else(|| format!("parameter name `{}` has no `.`", p.name))?;
            if prefix == "dynamics" {
                set_dynamics(robot, field, v)?;
            } else {
                set_objective(robot, inline, &globals, prefix, field, v)?;
            }
        }
    }
    let body = doc.to_string();
    let text = format!("{header}{body}");
    // Check: the text parses to the same game with the learned values.
    let back = d3g::scenario::parse(&text, "learned.toml")
        .map_err(|e| format!("the rewritten scenario does not parse: {e}"))?;
    for (i, (r, b)) in game.robots.iter().zip(&back.game.robots).enumerate() {
        if r.params.len() != b.params.len() {
            return Err(format!(
                "robot {i}: the rewritten scenario has other parameters"
            ));
        }
        for (k, (p, q)) in r.params.iter().zip(&b.params).enumerate() {
            let want = if p.learnable { learned[i][k] } else { p.value };
            if p.name != q.name || q.value != want || q.learnable != p.learnable {
                return Err(format!(
                    "robot {i}, {}: the rewritten scenario has {} = {}, expected {want}",
                    p.name, q.name, q.value
                ));
            }
        }
    }
    Ok(text)
}

/// The fallback: a plain `[[learned]]` table per robot with parameter names and values.
pub fn plain(game: &Game, learned: &[Vec<f64>], header: &str) -> String {
    let mut s = header.to_string();
    for (i, r) in game.robots.iter().enumerate() {
        s.push_str(&format!("\n[[learned]]\nrobot = {i}\n"));
        for (k, p) in r.params.iter().enumerate() {
            if p.learnable {
                s.push_str(&format!("\"{}\" = {:?}\n", p.name, learned[i][k]));
            }
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEXT: &str = r#"
# A comment that stays.
name = "t"
horizon = 5
dt = 0.1

[dynamics]
accel_gain = { value = 1.0, learn = true, init = 1.5 }

[[objective]]
term = "goal"
weight = 1.0   # goal weight
terminal_weight = 10.0
learn = true

[[objective]]
term = "control"
weight = 0.1

[[objective]]
term = "collision"
weight = 0.05
radius = 0.6
from_footprint = true
learn = ["weight", "radius"]

[[robots]]
model = "unicycle"
x0 = [0.0, 0.0, 0.0, 0.0]
goal = [1.0, 0.0]

[[robots]]
model = "unicycle"
x0 = [0.0, 1.0, 0.0, 0.0]
goal = [1.0, 1.0]
dynamics = { accel_gain = 0.8 }
[[robots.objective]]
term = "goal"
weight = 2.0
terminal_weight = 20.0
learn = true

[[robots]]
model = "unicycle"
x0 = [0.0, 2.0, 0.0, 0.0]
goal = [1.0, 2.0]
objective = [{ term = "control", weight = 0.2 }]
"#;

    #[test]
    fn learned_values_are_written_per_robot_and_parse_back() {
        let sc = d3g::scenario::parse(TEXT, "t.toml").unwrap();
        let learned: Vec<Vec<f64>> = sc
            .game
            .robots
            .iter()
            .enumerate()
            .map(|(i, r)| {
                r.params
                    .iter()
                    .map(|p| {
                        if p.learnable {
                            p.value * (1.1 + 0.01 * i as f64)
                        } else {
                            p.value
                        }
                    })
                    .collect()
            })
            .collect();
        let text = rewrite(TEXT, "t", &sc.game, &learned, "# header\n").unwrap();
        assert!(text.starts_with("# header\n"), "{text}");
        assert!(
            text.contains("# A comment that stays.") && text.contains("# goal weight"),
            "{text}"
        );
        assert!(text.contains("name = \"t-learned\""), "{text}");
        let back = d3g::scenario::parse(&text, "x").unwrap();
        for (r, l) in back.game.robots.iter().zip(&learned) {
            assert_eq!(&r.theta(), l);
        }
        // Robot 2's own inline objective list keeps its control entry and gains the others.
        assert!(text.contains("term = \"control\", weight = 0.2"), "{text}");
        // from_footprint is kept in the copies of the collision entry.
        assert_eq!(text.matches("from_footprint = true").count(), 4, "{text}");
    }
}
