//! The learned scenario: a scenario's own text with learned values written in as every
//! robot's own true values (what `d3g learn` saves as `learned.toml`).
//!
//! The text is edited with `toml_edit`, so its comments and layout stay. Where a value goes
//! is decided by the parameter's [`ParamSource`] (the key its value was read from) and
//! [`ParamId`] (what it is), never by its display name:
//! - a value read from the robot's own table (`robots[i]…`) is replaced where it is;
//! - a dynamics parameter set in `[dynamics]` or left to the model's default goes to
//!   `robots[i].dynamics`;
//! - a field of a global `[[objective]]` entry goes to a copy of that entry added to the
//!   robot's own objective list (which replaces the global entry for this robot; the
//!   fields of one entry share one copy);
//! - a term field left to its default is written into the entry that gave the term.

use super::values::index;
use super::Scenario;
use crate::game::{Param, ParamId, ParamSource, Robot};
use toml_edit::{value, ArrayOfTables, DocumentMut, InlineTable, Item, Table, TableLike, Value};

/// The scenario's text with every robot's learnable parameters set to `learned[i]` (in
/// `robots[i].params` order), renamed `<name>-learned`, with `header` (comment lines) on
/// top.
///
/// For a scenario from [`super::parse`] the result parses back to the same game with the
/// learned values. It cannot fail: a value with no place in the text (possible only for a
/// game changed after parsing) is listed in a comment at the end instead.
pub fn rewrite(scenario: &Scenario, learned: &[Vec<f64>], header: &str) -> String {
    let Ok(mut doc) = scenario.text().parse::<DocumentMut>() else {
        // Not reached for a parsed scenario: the text was read by the same TOML parser.
        return format!(
            "{header}# The text below could not be edited; the learned values are listed \
             above.\n{}",
            scenario.text()
        );
    };
    set_name(&mut doc, &format!("{}-learned", scenario.name));
    let mut missed = String::new();
    for (i, robot) in scenario.game.robots.iter().enumerate() {
        let mut copies = Vec::new();
        for (k, p) in robot.params.iter().enumerate() {
            let Some(&v) = learned.get(i).and_then(|l| l.get(k)) else {
                continue;
            };
            if p.learnable && write(doc.as_table_mut(), i, robot, p, v, &mut copies).is_none() {
                missed.push_str(&format!("# robot {i}: {} = {v:?}\n", p.name));
            }
        }
    }
    let mut text = format!("{header}{doc}");
    if !missed.is_empty() {
        text.push_str("\n# Learned values with no key in this scenario (not written above):\n");
        text.push_str(&missed);
    }
    text
}

/// Sets `name = "…"` in place, keeping its comments and spacing.
fn set_name(doc: &mut DocumentMut, name: &str) {
    if let Some(old) = doc.get_mut("name").and_then(Item::as_value_mut) {
        let decor = old.decor().clone();
        *old = Value::from(name);
        *old.decor_mut() = decor;
    }
}

/// Writes parameter `p` of robot `i` with value `v`; `copies` records the global entries
/// already copied into the robot (entry path, index in the robot's objective list).
fn write(
    root: &mut dyn TableLike,
    i: usize,
    robot: &Robot,
    p: &Param,
    v: f64,
    copies: &mut Vec<(String, usize)>,
) -> Option<()> {
    match (&p.id, &p.source) {
        (_, ParamSource::Robot(key)) => {
            let (entry, field) = key.rsplit_once('.')?;
            set_key(table_at(root, entry)?, field, v);
            Some(())
        }
        (ParamId::Dynamics(name), _) => set_dynamics(table_at(root, &index("robots", i))?, name, v),
        (ParamId::Term { field, .. }, ParamSource::Global(key)) => {
            let (entry, _) = key.rsplit_once('.')?;
            set_in_copy(root, i, entry, field, v, copies)
        }
        (ParamId::Term { term, nth, field }, ParamSource::Default) => {
            // The entry that gave the term is the one its (required) weight was read from.
            let weight = ParamId::Term {
                term: term.clone(),
                nth: *nth,
                field: "weight".into(),
            };
            let w = robot.param_id_index(&weight)?;
            match &robot.params[w].source {
                ParamSource::Robot(key) => {
                    set_key(table_at(root, key.rsplit_once('.')?.0)?, field, v);
                    Some(())
                }
                ParamSource::Global(key) => {
                    set_in_copy(root, i, key.rsplit_once('.')?.0, field, v, copies)
                }
                ParamSource::Default => None,
            }
        }
    }
}

/// Sets `field` in robot `i`'s copy of the global entry at `entry`, copying it first.
fn set_in_copy(
    root: &mut dyn TableLike,
    i: usize,
    entry: &str,
    field: &str,
    v: f64,
    copies: &mut Vec<(String, usize)>,
) -> Option<()> {
    let n = match copies.iter().find(|(e, _)| e == entry) {
        Some(&(_, n)) => n,
        None => {
            let copy = fresh(table_at(root, entry)?);
            let n = push_entry(root, i, copy)?;
            copies.push((entry.to_string(), n));
            n
        }
    };
    let path = index(&format!("{}.objective", index("robots", i)), n);
    set_key(table_at(root, &path)?, field, v);
    Some(())
}

/// Adds `entry` to robot `i`'s objective list (created in the robot's style, inline or
/// not, if it has none); returns its index there.
fn push_entry(root: &mut dyn TableLike, i: usize, entry: Table) -> Option<usize> {
    let inline_robot = !matches!(root.get("robots"), Some(Item::ArrayOfTables(_)));
    let robot = table_at(root, &index("robots", i))?;
    match robot.get_mut("objective") {
        Some(Item::ArrayOfTables(a)) => {
            a.push(entry);
            Some(a.len() - 1)
        }
        Some(Item::Value(Value::Array(a))) => {
            a.push(entry.into_inline_table());
            Some(a.len() - 1)
        }
        Some(_) => None,
        None if inline_robot => {
            let mut a = toml_edit::Array::new();
            a.push(entry.into_inline_table());
            robot.insert("objective", Item::Value(Value::Array(a)));
            Some(0)
        }
        None => {
            let mut a = ArrayOfTables::new();
            a.push(entry);
            robot.insert("objective", Item::ArrayOfTables(a));
            Some(0)
        }
    }
}

/// The table at a key path (`robots[2].objective[1]`, `robots[0].dynamics`; empty: `t`).
fn table_at<'a>(t: &'a mut dyn TableLike, path: &str) -> Option<&'a mut dyn TableLike> {
    if path.is_empty() {
        return Some(t);
    }
    let (head, rest) = path.split_once('.').unwrap_or((path, ""));
    let (name, at) = match head.split_once('[') {
        Some((name, k)) => (name, Some(k.strip_suffix(']')?.parse::<usize>().ok()?)),
        None => (head, None),
    };
    let item = t.get_mut(name)?;
    let next: &mut dyn TableLike = match (at, item) {
        (None, item) => item.as_table_like_mut()?,
        (Some(k), Item::ArrayOfTables(a)) => a.get_mut(k)?,
        (Some(k), Item::Value(Value::Array(a))) => a.get_mut(k)?.as_inline_table_mut()?,
        (Some(_), _) => return None,
    };
    table_at(next, rest)
}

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

/// Sets dynamics parameter `name` in the robot's own `dynamics` (a number, or the `value`
/// of a table), creating the table inline if the robot has none.
fn set_dynamics(robot: &mut dyn TableLike, name: &str, v: f64) -> Option<()> {
    match robot.get_mut("dynamics") {
        Some(item) => {
            let t = item.as_table_like_mut()?;
            match t.get_mut(name) {
                Some(p) if p.is_table_like() => set_key(p.as_table_like_mut()?, "value", v),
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
    Some(())
}

/// A copy of a table without its document position (so it is written where it is put).
fn fresh(t: &dyn TableLike) -> Table {
    let mut out = Table::new();
    for (k, v) in t.iter() {
        out.insert(k, v.clone());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::parse;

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

    /// Every learnable value scaled by a robot-dependent factor.
    fn perturbed(sc: &Scenario) -> Vec<Vec<f64>> {
        sc.game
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
            .collect()
    }

    #[test]
    fn learned_values_are_written_per_robot_and_parse_back() {
        let sc = parse(TEXT, "t.toml").unwrap();
        let learned = perturbed(&sc);
        let text = rewrite(&sc, &learned, "# header\n");
        assert!(text.starts_with("# header\n"), "{text}");
        assert!(
            text.contains("# A comment that stays.") && text.contains("# goal weight"),
            "{text}"
        );
        assert!(text.contains("name = \"t-learned\""), "{text}");
        let back = parse(&text, "x").unwrap();
        for (r, l) in back.game.robots.iter().zip(&learned) {
            assert_eq!(&r.theta(), l);
        }
        // Robot 2's own inline objective list keeps its control entry and gains the others.
        assert!(text.contains("term = \"control\", weight = 0.2"), "{text}");
        // from_footprint is kept in the copies of the collision entry.
        assert_eq!(text.matches("from_footprint = true").count(), 4, "{text}");
        assert!(!text.contains("no key in this scenario"), "{text}");
    }

    #[test]
    fn defaults_and_flag_only_tables_are_written_where_they_belong() {
        // A learned term field left to its default (obstacle.radius), in a global and in a
        // robot's own entry, and a learned dynamics parameter whose robot table only sets
        // the flag.
        let text = r#"name = "d"
horizon = 4
dt = 0.1

[[obstacles]]
center = [5.0, 5.0]
radius = 0.5

[[objective]]
term = "obstacle"
weight = 0.1
learn = ["weight", "radius"]

[[robots]]
model = "unicycle"
x0 = [0.0, 0.0, 0.0, 0.0]
goal = [1.0, 0.0]

[[robots]]
model = "unicycle"
x0 = [0.0, 1.0, 0.0, 0.0]
goal = [1.0, 1.0]
dynamics = { accel_gain = { learn = true } }
objective = [{ term = "obstacle", weight = 0.2, learn = ["radius"] }]
"#;
        let sc = parse(text, "d.toml").unwrap();
        let r = &sc.game.robots[1];
        let k = r.param_index("obstacle.radius").unwrap();
        assert_eq!(r.params[k].source, ParamSource::Default);
        let learned = perturbed(&sc);
        let out = rewrite(&sc, &learned, "");
        let back = parse(&out, "x").unwrap();
        for (r, l) in back.game.robots.iter().zip(&learned) {
            assert_eq!(&r.theta(), l, "{out}");
        }
        for (a, b) in sc.game.robots.iter().zip(&back.game.robots) {
            let flags = |r: &Robot| r.params.iter().map(|p| p.learnable).collect::<Vec<_>>();
            assert_eq!(flags(a), flags(b), "{out}");
        }
        assert!(!out.contains("no key in this scenario"), "{out}");
    }

    #[test]
    fn a_value_with_no_key_is_listed_not_lost() {
        let mut sc = parse(TEXT, "t.toml").unwrap();
        // A term added in code has no entry in the text.
        let r = &mut sc.game.robots[0];
        r.add_term(std::sync::Arc::new(crate::cost::Speed), 0.5, None);
        let k = r.params.len() - 2;
        r.params[k].learnable = true;
        let learned = sc.game.thetas();
        let out = rewrite(&sc, &learned, "");
        assert!(out.contains("# robot 0: speed.weight = 0.5"), "{out}");
        parse(&out, "x").unwrap();
    }
}
