//! CSV: `demo,robot,t,<states>,<controls>` rows (the trajectory table with a demo column).

use crate::plural;
use crate::table::{columns, trajectory_table};
use d3g::demo::Demo;
use d3g::{Game, Trajectory};
use std::collections::{BTreeSet, HashMap};

/// The CSV bytes of `demos`: `demo,robot,t,<columns>` rows.
pub(crate) fn csv_bytes(game: &Game, demos: &[Demo]) -> Result<Vec<u8>, String> {
    let mut header = Vec::new();
    let mut rows = Vec::new();
    for (d, demo) in demos.iter().enumerate() {
        let (h, r) = trajectory_table(game, &demo.robots);
        header = h;
        rows.extend(r.into_iter().map(|mut row| {
            row.insert(0, d.to_string());
            row
        }));
    }
    if header.is_empty() {
        header = trajectory_table(game, &[]).0;
    }
    header.insert(0, "demo".to_string());
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(&header).map_err(|e| e.to_string())?;
    for row in &rows {
        w.write_record(row).map_err(|e| e.to_string())?;
    }
    w.into_inner().map_err(|e| e.error().to_string())
}

/// A cell as an error message shows it: its first line, at most 40 characters (`…` when
/// cut). A stray quote makes the CSV reader take the rest of the file as one cell.
fn clipped(cell: &str) -> String {
    let first = cell.lines().next().unwrap_or("");
    let mut out: String = first.chars().take(40).collect();
    if out.len() < cell.len() {
        out.push('…');
    }
    out
}

/// One CSV cell read as a number: `Ok(None)` for an empty cell.
pub(crate) fn csv_number(line: u64, col: &str, cell: &str) -> Result<Option<f64>, String> {
    if cell.is_empty() {
        return Ok(None);
    }
    cell.parse::<f64>().map(Some).map_err(|_| {
        let cell = clipped(cell);
        format!("line {line}, column `{col}`: `{cell}` is not a number")
    })
}

pub(crate) fn csv_index(line: u64, col: &str, cell: &str) -> Result<usize, String> {
    cell.parse::<usize>().map_err(|_| {
        let cell = clipped(cell);
        format!("line {line}, column `{col}`: `{cell}` is not a non-negative integer")
    })
}

/// A CSV row: its line, state and control.
type CsvRow = (u64, Vec<f64>, Vec<f64>);

pub(crate) fn read_csv(text: &str, game: &Game) -> Result<Vec<Demo>, String> {
    let m = game.robots.len();
    let horizon = game.horizon;
    let cols = columns(game);
    let expected_header = format!("demo,robot,t,{}", cols.join(","));
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    let mut records = reader.records();
    let header = match records.next() {
        None => return Err(format!("is empty; expected the header {expected_header}")),
        Some(r) => r.map_err(|e| format!("line 1: malformed header: {}", shown(&e.to_string())))?,
    };
    let names: Vec<String> = header.iter().map(str::to_string).collect();
    let col_of = csv_columns(&names, &cols, &expected_header)?;
    let records: Vec<csv::StringRecord> = records
        .map(|rec| {
            rec.map_err(|e| {
                let line = e.position().map_or(0, |p| p.line());
                format!("line {line}: malformed row: {}", shown(&e.to_string()))
            })
        })
        .collect::<Result<_, _>>()?;
    check_extent(&records, m, horizon)?;

    // Rows, keyed by (demo, robot, t) -> (line, state, control).
    let mut rows: HashMap<(usize, usize, usize), CsvRow> = HashMap::new();
    let mut demos_seen: BTreeSet<usize> = BTreeSet::new();
    let mut robots_seen = vec![false; m];
    for rec in records {
        let line = rec.position().map_or(0, |p| p.line());
        if rec.len() == 1 && rec.get(0) == Some("") {
            continue; // a blank line
        }
        if rec.len() != names.len() {
            return Err(format!(
                "line {line}: malformed row: {} cells, expected {} (the header's columns {})",
                rec.len(),
                names.len(),
                shown(&names.join(","))
            ));
        }
        let d = csv_index(line, "demo", &rec[0])?;
        let i = csv_index(line, "robot", &rec[1])?;
        let t = csv_index(line, "t", &rec[2])?;
        if i >= m {
            return Err(format!(
                "line {line}: robot {i} does not exist; the scenario has {} (0..={})",
                plural(m, "robot", "robots"),
                m - 1
            ));
        }
        if t > horizon {
            return Err(format!(
                "line {line}: t = {t} is beyond the horizon; the scenario has T = {horizon}, so t = 0..={horizon}"
            ));
        }
        let (x, u) = csv_values(line, &rec, game, i, t, &cols, &col_of)?;
        if let Some(prev) = rows.get(&(d, i, t)) {
            return Err(format!(
                "line {line}: duplicate row for demo {d}, robot {i}, t = {t} (first at line {})",
                prev.0
            ));
        }
        rows.insert((d, i, t), (line, x, u));
        demos_seen.insert(d);
        robots_seen[i] = true;
    }
    assemble_csv(rows, &demos_seen, &robots_seen, horizon)
}

/// At most 60 characters of `s` for a message, control characters escaped (`\u{1}`), with
/// the length when cut: a garbage file's header line is not echoed whole.
pub(crate) fn shown(s: &str) -> String {
    const MAX: usize = 60;
    let mut out = String::new();
    for (k, c) in s.chars().enumerate() {
        if k == MAX {
            out.push_str(&format!("… ({} characters in all)", s.chars().count()));
            break;
        }
        if c.is_control() {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
    }
    out
}

/// The robots and steps the rows name, against the scenario's, before any value is read:
/// a file of another game (more than one row outside it) is reported as such, not by its
/// first odd cell.
fn check_extent(records: &[csv::StringRecord], m: usize, horizon: usize) -> Result<(), String> {
    let index =
        |rec: &csv::StringRecord, k: usize| rec.get(k).and_then(|c| c.parse::<usize>().ok());
    let robots = records.iter().filter_map(|r| index(r, 1)).max();
    let steps = records.iter().filter_map(|r| index(r, 2)).max();
    let (Some(robots), Some(steps)) = (robots, steps) else {
        return Ok(());
    };
    let outside = records
        .iter()
        .filter(|r| index(r, 1).is_some_and(|i| i >= m) || index(r, 2).is_some_and(|t| t > horizon))
        .count();
    // One odd row is reported by its line; many are a file of another game.
    if outside > 1 {
        return Err(format!(
            "{outside} rows are outside the scenario's game: the rows are of robots 0..={robots} and t = 0..={steps}; the scenario has {} and \
             horizon T = {horizon} (t = 0..={horizon}): a file of another game?",
            plural(m, "robot", "robots")
        ));
    }
    Ok(())
}

/// The CSV header's value columns: every name one of the game's `cols`, each once, none
/// missing; returns each column's cell index.
pub(crate) fn csv_columns<'a>(
    names: &'a [String],
    cols: &[&str],
    expected_header: &str,
) -> Result<HashMap<&'a str, usize>, String> {
    if names.len() < 3 || names[..3] != ["demo", "robot", "t"] {
        return Err(format!(
            "line 1: the header must start with demo,robot,t; expected {expected_header}, got {}",
            shown(&names.join(","))
        ));
    }
    // Value columns: every name must be one of the game's, each at most once.
    let mut col_of: HashMap<&str, usize> = HashMap::new();
    for (k, name) in names.iter().enumerate().skip(3) {
        if !cols.contains(&name.as_str()) {
            return Err(format!(
                "line 1: unknown column `{}`; expected the header {expected_header}",
                shown(name)
            ));
        }
        if col_of.insert(name.as_str(), k).is_some() {
            return Err(format!("line 1: column `{name}` appears twice"));
        }
    }
    if let Some(missing) = cols.iter().find(|c| !col_of.contains_key(*c)) {
        return Err(format!(
            "line 1: missing column `{missing}`; expected the header {expected_header}"
        ));
    }

    Ok(col_of)
}

/// One CSV row's state and control of robot i at step t (no control at t = T); cells of
/// quantities the robot's model lacks must be empty.
pub(crate) fn csv_values(
    line: u64,
    rec: &csv::StringRecord,
    game: &Game,
    i: usize,
    t: usize,
    cols: &[&str],
    col_of: &HashMap<&str, usize>,
) -> Result<(Vec<f64>, Vec<f64>), String> {
    let horizon = game.horizon;
    let model = &game.robots[i].model;
    let (sn, cn) = (model.state_names(), model.control_names());
    let mut x = vec![f64::NAN; sn.len()];
    let mut u = vec![f64::NAN; cn.len()];
    for &c in cols {
        let cell = &rec[col_of[c]];
        let v = csv_number(line, c, cell)?;
        // Where the cell goes for this robot's model: a state, a control, or nowhere.
        let slot = match sn.iter().position(|n| *n == c) {
            Some(k) => Some((true, k)),
            None => cn.iter().position(|n| *n == c).map(|k| (false, k)),
        };
        match slot {
            Some((is_state, k)) if is_state || t < horizon => {
                let what = if is_state { "state" } else { "control" };
                let v = match v {
                    None => {
                        return Err(format!(
                            "line {line}, column `{c}`: empty; robot {i}'s model `{}` has {what} `{c}`, expected a number",
                            model.name()
                        ))
                    }
                    Some(v) if !v.is_finite() => {
                        return Err(format!(
                            "line {line}, column `{c}`: {cell} is not finite; expected a finite number"
                        ))
                    }
                    Some(v) => v,
                };
                if is_state {
                    x[k] = v;
                } else {
                    u[k] = v;
                }
            }
            _ if v.is_some_and(|v| !v.is_nan()) => {
                let why = if slot.is_some() {
                    format!("there is no control at the last step t = T = {horizon}")
                } else {
                    format!("robot {i}'s model `{}` has no quantity `{c}`", model.name())
                };
                let cell = clipped(cell);
                return Err(format!(
                    "line {line}, column `{c}`: `{cell}`; expected an empty cell: {why}"
                ));
            }
            _ => {}
        }
    }
    if t == horizon {
        u.clear();
    }
    Ok((x, u))
}

/// The demonstrations from rows keyed by (demo, robot, t): demos numbered from 0 without
/// gaps, every robot present, every step t = 0..=T present.
pub(crate) fn assemble_csv(
    mut rows: HashMap<(usize, usize, usize), CsvRow>,
    demos_seen: &BTreeSet<usize>,
    robots_seen: &[bool],
    horizon: usize,
) -> Result<Vec<Demo>, String> {
    let m = robots_seen.len();
    let Some(&last_demo) = demos_seen.iter().next_back() else {
        return Err("has a header but no rows".into());
    };
    if let Some(d) = (0..=last_demo).find(|d| !demos_seen.contains(d)) {
        return Err(format!(
            "no rows for demo {d}; demos are numbered from 0 without gaps (the file has demos up to {last_demo})"
        ));
    }
    let seen = robots_seen.iter().filter(|s| **s).count();
    if let Some(i) = robots_seen.iter().position(|s| !s) {
        return Err(format!(
            "no rows for robot {i}: the file has {}, the scenario has {}",
            plural(seen, "robot", "robots"),
            plural(m, "robot", "robots")
        ));
    }
    let mut demos = Vec::with_capacity(demos_seen.len());
    for d in 0..=last_demo {
        let mut demo = Demo {
            robots: Vec::with_capacity(m),
        };
        for i in 0..m {
            let present: Vec<bool> = (0..=horizon)
                .map(|t| rows.contains_key(&(d, i, t)))
                .collect();
            if let Some(t) = present.iter().position(|p| !p) {
                let last = present.iter().rposition(|p| *p);
                return Err(match last {
                    None => format!("no rows for demo {d}, robot {i}"),
                    Some(l) if l + 1 == t => format!(
                        "demo {d}, robot {i}: rows stop at t = {l}; expected t = 0..={horizon} (the scenario's horizon T = {horizon})"
                    ),
                    Some(_) => format!("no row for demo {d}, robot {i}, t = {t}"),
                });
            }
            let mut states = Vec::with_capacity(horizon + 1);
            let mut controls = Vec::with_capacity(horizon);
            for t in 0..=horizon {
                let (_, x, u) = rows.remove(&(d, i, t)).expect("checked present");
                states.push(x);
                if t < horizon {
                    controls.push(u);
                }
            }
            demo.robots.push(Trajectory { states, controls });
        }
        demos.push(demo);
    }
    Ok(demos)
}

#[cfg(test)]
mod clip_tests {
    use super::*;

    /// A cell that swallowed the rest of the file (a stray quote) is shown by its start.
    #[test]
    fn a_huge_multi_line_cell_is_shown_clipped() {
        let cell = format!(".0\n{}", "0,0,1,0.0\n".repeat(500));
        let e = csv_number(34, "ay", &cell).unwrap_err();
        assert_eq!(e, "line 34, column `ay`: `.0…` is not a number");
        let long = "x".repeat(100);
        let e = csv_index(2, "t", &long).unwrap_err();
        assert!(e.len() < 100 && e.contains('…'), "{e}");
        assert_eq!(
            csv_number(5, "py", "abc").unwrap_err(),
            "line 5, column `py`: `abc` is not a number"
        );
    }
}
