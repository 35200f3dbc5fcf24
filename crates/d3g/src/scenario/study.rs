//! Study files (TOML): several scenarios learned together, with the parameters they share.
//!
//! ```toml
//! share = ["collision.weight"]
//! [[game]]
//! scenario = "crossing-3.toml"   # a path (relative to the study file) or a built-in name
//! demos = "crossing-3.csv"       # optional: else generated from the scenario's [learning]
//! [learning]                     # optional: the scenario [learning] keys but `tie`
//! ```
//!
//! The library does no file I/O: [`parse_study`] returns the paths as written; the caller
//! reads the scenarios and demonstrations. Schema: `docs/cli.md` (`d3g learn-joint`).

use super::values::{as_array, as_str, as_table, index, Ctx, Res, Tab};
use super::{parse_learning, LearningSpec, ScenarioError};
use toml::Table;

/// One game of a study.
#[derive(Debug, Clone, PartialEq)]
pub struct StudyGame {
    /// Its scenario: a path as written (relative to the study file) or a built-in name.
    pub scenario: String,
    /// Its demonstration file, as written; `None`: generate them from the scenario.
    pub demos: Option<String>,
    /// Its name in output files (default: the scenario's name).
    pub name: Option<String>,
}

/// A parsed study.
#[derive(Debug, Clone, PartialEq)]
pub struct Study {
    /// The games, in file order.
    pub games: Vec<StudyGame>,
    /// Parameters (or tie names) shared across the games.
    pub share: Vec<String>,
    /// The study's `[learning]` table (`None`: the first game's scenario's).
    pub learning: Option<LearningSpec>,
}

/// Parses a study file's text; errors name `origin` and the key.
pub fn parse_study(text: &str, origin: &str) -> Result<Study, ScenarioError> {
    let ctx = Ctx { origin };
    let root: Table = text.parse().map_err(|e| ctx.syntax(text, &e))?;
    let tab = Tab {
        ctx: &ctx,
        path: "",
        table: &root,
    };
    tab.check_keys(&["description", "share", "game", "learning"], " in a study")?;
    let games_v = tab.req("game", "[[game]] tables with `scenario` (and `demos`)")?;
    let list = as_array(&ctx, "game", games_v, "[[game]] tables")?;
    if list.is_empty() {
        return ctx.err("game", "expected at least one [[game]]");
    }
    let mut games = Vec::with_capacity(list.len());
    for (g, v) in list.iter().enumerate() {
        let key = index("game", g);
        let table = as_table(&ctx, &key, v, "a [[game]] table")?;
        let t = Tab {
            ctx: &ctx,
            path: &key,
            table,
        };
        t.check_keys(&["scenario", "demos", "name"], " in a [[game]]")?;
        games.push(StudyGame {
            scenario: t
                .need("scenario", "a scenario file or built-in name", as_str)?
                .to_string(),
            demos: t.opt("demos", as_str)?.map(str::to_string),
            name: t.opt("name", as_str)?.map(str::to_string),
        });
    }
    let share = match tab.get("share") {
        None => Vec::new(),
        Some(v) => as_array(&ctx, "share", v, "an array of parameter or tie names")?
            .iter()
            .enumerate()
            .map(|(k, s)| as_str(&ctx, &index("share", k), s).map(str::to_string))
            .collect::<Res<Vec<_>>>()?,
    };
    let learning = match root.get("learning") {
        None => None,
        Some(v) => {
            if v.get("tie").is_some() {
                return ctx.err(
                    "learning.tie",
                    "ties within a game belong in its scenario's [learning]; across games, \
                     list the names in `share`",
                );
            }
            Some(parse_learning(&ctx, v)?)
        }
    };
    Ok(Study {
        games,
        share,
        learning,
    })
}
