//! `[learning] tie`: parameters shared by several robots, resolved against the built game
//! into [`Tie`]s (robot, parameter index), with errors that name the entry.
//!
//! An entry is a parameter's display name (every robot that learns it shares one value)
//! or a table `{ param = "goal.weight", robots = [0, 2], name = "g" }`.

use super::values::{as_array, as_str, as_table, as_usize, index, Ctx, Res, Tab};
use crate::game::Game;
use crate::learn::{Theta, Tie};
use toml::Value;

const KEY: &str = "learning.tie";

/// The ties of `[learning] tie` (`v`) in `game`, whose initial guesses are `init`.
pub(super) fn parse_ties(ctx: &Ctx, v: &Value, game: &Game, init: &[Vec<f64>]) -> Res<Vec<Tie>> {
    let entries = as_array(
        ctx,
        KEY,
        v,
        "an array of parameter names or { param, robots, name } tables",
    )?;
    let mut ties: Vec<Tie> = Vec::with_capacity(entries.len());
    for (e, entry) in entries.iter().enumerate() {
        let key = index(KEY, e);
        let tie = parse_entry(ctx, &key, entry, game)?;
        if let Some(other) = ties.iter().position(|t| t.name == tie.name) {
            return ctx.err(
                &key,
                format!(
                    "the name `{}` is already used by {}; give this tie its own `name`",
                    tie.name,
                    index(KEY, other)
                ),
            );
        }
        for (o, other) in ties.iter().enumerate() {
            if let Some(&(i, k)) = tie.copies.iter().find(|c| other.copies.contains(c)) {
                return ctx.err(
                    &key,
                    format!(
                        "robot {i}'s `{}` is also in {}: a parameter can be in one tie only \
                         (list all its robots in one entry)",
                        game.robots[i].params[k].name,
                        index(KEY, o)
                    ),
                );
            }
        }
        // Bounds and initial values, checked entry by entry so that the error names it.
        let mut theta = Theta::from_game(game)
            .tied(std::slice::from_ref(&tie))
            .map_err(|m| ctx.error(&key, m))?;
        theta.set_values(init);
        theta
            .check_tied_values()
            .map_err(|m| ctx.error(&key, format!("{m} (their `init` values)")))?;
        ties.push(tie);
    }
    Ok(ties)
}

fn parse_entry(ctx: &Ctx, key: &str, entry: &Value, game: &Game) -> Res<Tie> {
    let (param, name, robots) = match entry {
        Value::String(p) => (p.as_str(), p.as_str(), None),
        Value::Table(_) => {
            let table = as_table(ctx, key, entry, "a table")?;
            let tab = Tab {
                ctx,
                path: key,
                table,
            };
            tab.check_keys(&["param", "robots", "name"], " in a tie")?;
            let param = tab.need("param", "a parameter name such as \"goal.weight\"", as_str)?;
            let name = tab.opt("name", as_str)?.unwrap_or(param);
            let robots = tab.opt("robots", |c, k, v| robot_list(c, k, v, game))?;
            (param, name, robots)
        }
        _ => {
            return ctx.err(
                key,
                "expected a parameter name (\"collision.weight\") or a table \
                 { param = \"goal.weight\", robots = [0, 2] }",
            )
        }
    };
    known_param(ctx, key, param, game)?;
    match robots {
        None => {
            let tie = Tie {
                name: name.to_string(),
                ..Tie::all_learning(game, param)
            };
            if tie.copies.is_empty() {
                return ctx.err(
                    key,
                    format!("no robot learns `{param}` (set `learn = true` on it)"),
                );
            }
            Ok(tie)
        }
        Some(robots) => {
            for &i in &robots {
                let r = &game.robots[i];
                match r.param_index(param) {
                    None => return ctx.err(key, format!("robot {i} has no parameter `{param}`")),
                    Some(k) if !r.params[k].learnable => {
                        return ctx.err(
                            key,
                            format!(
                                "robot {i}'s `{param}` is not learnable (set `learn = true` on \
                                 it): only learned parameters can be tied"
                            ),
                        )
                    }
                    Some(_) => {}
                }
            }
            Tie::by_name(game, name, param, &robots).map_err(|m| ctx.error(key, m))
        }
    }
}

/// Refuses a name no robot has, listing the learnable names.
fn known_param(ctx: &Ctx, key: &str, param: &str, game: &Game) -> Res<()> {
    if game.robots.iter().any(|r| r.param_index(param).is_some()) {
        return Ok(());
    }
    let mut learnable: Vec<&str> = game
        .robots
        .iter()
        .flat_map(|r| {
            r.params
                .iter()
                .filter(|p| p.learnable)
                .map(|p| p.name.as_str())
        })
        .collect();
    learnable.sort_unstable();
    learnable.dedup();
    ctx.err(
        key,
        format!(
            "unknown parameter `{param}`; the learnable ones here are: {}",
            if learnable.is_empty() {
                "(none)".to_string()
            } else {
                learnable.join(", ")
            }
        ),
    )
}

fn robot_list(ctx: &Ctx, key: &str, v: &Value, game: &Game) -> Res<Vec<usize>> {
    let list = as_array(ctx, key, v, "an array of robot indices")?;
    if list.is_empty() {
        return ctx.err(key, "expected at least one robot index");
    }
    let m = game.robots.len();
    let mut out = Vec::with_capacity(list.len());
    for (j, x) in list.iter().enumerate() {
        let k = index(key, j);
        let i = as_usize(ctx, &k, x)?;
        if i >= m {
            return ctx.err(
                &k,
                format!(
                    "robot index {i} is out of range; expected 0..={} ({m} robots)",
                    m - 1
                ),
            );
        }
        out.push(i);
    }
    Ok(out)
}
