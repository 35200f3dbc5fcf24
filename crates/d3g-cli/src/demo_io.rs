//! Demonstration files: CSV, JSON, NumPy `.npy` and `.npz`, chosen by the file extension.
//!
//! Every reader checks the file against the scenario's game (robot count, horizon, state and
//! control dimensions, finiteness, duplicate and missing rows) and refuses it with one message
//! that names the file, the place in it (CSV line and column, JSON path, NumPy array and
//! element) and what was expected; then it runs [`Demo::check`]. Layouts: `docs/cli.md`.

use crate::io::{ensure_dir, write_atomic, write_csv};
use crate::output::{columns, trajectory_table, Trajectory};
use anyhow::{anyhow, bail, Context, Result};
use d3g::demo::Demo;
use d3g::Game;
use serde_json::{json, Value};
use std::collections::{BTreeSet, HashMap};
use std::io::Cursor;
use std::path::Path;

/// A demonstration file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// `demo,robot,t,<states>,<controls>` rows.
    Csv,
    /// One JSON document.
    Json,
    /// One float64 array `(D, m, T+1, n+mu)`.
    Npy,
    /// Arrays `states`, `controls`, `x0`.
    Npz,
}

impl Format {
    /// The format of a path, from its extension.
    pub fn of(path: &Path) -> Result<Format> {
        let ext = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase());
        match ext.as_deref() {
            Some("csv") => Ok(Format::Csv),
            Some("json") => Ok(Format::Json),
            Some("npy") => Ok(Format::Npy),
            Some("npz") => Ok(Format::Npz),
            _ => bail!(
                "{}: unknown demonstration file type; the name must end in .csv, .json, .npy or .npz",
                path.display()
            ),
        }
    }
}

/// Writes demonstrations of `game` (scenario `scenario`) to `path`, in the format of its
/// extension, atomically; creates the parent directory if needed.
pub fn write(path: &Path, scenario: &str, game: &Game, demos: &[Demo]) -> Result<()> {
    let format = Format::of(path)?;
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        ensure_dir(parent)?;
    }
    match format {
        Format::Csv => write_csv_file(path, game, demos),
        Format::Json => {
            let mut bytes = serde_json::to_vec_pretty(&to_json(scenario, game, demos))?;
            bytes.push(b'\n');
            write_atomic(path, &bytes)
        }
        Format::Npy => write_atomic(path, &npy_bytes(path, game, demos)?),
        Format::Npz => write_atomic(path, &npz_bytes(game, demos)?),
    }
}

/// Reads demonstrations from `path` (format by extension) and checks them against `game`.
pub fn read(path: &Path, game: &Game) -> Result<Vec<Demo>> {
    let format = Format::of(path)?;
    let file = path.display().to_string();
    let fail = |msg: String| anyhow!("{file}: {msg}");
    let demos = match format {
        Format::Csv => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read demonstration file `{file}`"))?;
            read_csv(&text, game).map_err(fail)?
        }
        Format::Json => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read demonstration file `{file}`"))?;
            read_json(&text, game).map_err(fail)?
        }
        Format::Npy | Format::Npz => {
            let bytes = std::fs::read(path)
                .with_context(|| format!("cannot read demonstration file `{file}`"))?;
            if format == Format::Npy {
                read_npy(&bytes, game).map_err(fail)?
            } else {
                read_npz(&bytes, game).map_err(fail)?
            }
        }
    };
    if demos.is_empty() {
        return Err(fail("contains no demonstrations".into()));
    }
    for (d, demo) in demos.iter().enumerate() {
        demo.check(game)
            .map_err(|e| fail(format!("demonstration {d}: {e}")))?;
    }
    Ok(demos)
}

fn plural(n: usize, one: &str, many: &str) -> String {
    format!("{n} {}", if n == 1 { one } else { many })
}

// ---------------------------------------------------------------------------------------
// CSV

fn write_csv_file(path: &Path, game: &Game, demos: &[Demo]) -> Result<()> {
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
    write_csv(path, &header, &rows)
}

/// One CSV cell read as a number: `Ok(None)` for an empty cell.
fn csv_number(line: u64, col: &str, cell: &str) -> Result<Option<f64>, String> {
    if cell.is_empty() {
        return Ok(None);
    }
    cell.parse::<f64>()
        .map(Some)
        .map_err(|_| format!("line {line}, column `{col}`: `{cell}` is not a number"))
}

fn csv_index(line: u64, col: &str, cell: &str) -> Result<usize, String> {
    cell.parse::<usize>()
        .map_err(|_| format!("line {line}, column `{col}`: `{cell}` is not a non-negative integer"))
}

/// A CSV row: its line, state and control.
type CsvRow = (u64, Vec<f64>, Vec<f64>);

fn read_csv(text: &str, game: &Game) -> Result<Vec<Demo>, String> {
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
        Some(r) => r.map_err(|e| format!("line 1: malformed header: {e}"))?,
    };
    let names: Vec<String> = header.iter().map(str::to_string).collect();
    let col_of = csv_columns(&names, &cols, &expected_header)?;

    // Rows, keyed by (demo, robot, t) -> (line, state, control).
    let mut rows: HashMap<(usize, usize, usize), CsvRow> = HashMap::new();
    let mut demos_seen: BTreeSet<usize> = BTreeSet::new();
    let mut robots_seen = vec![false; m];
    for rec in records {
        let rec = rec.map_err(|e| {
            let line = e.position().map_or(0, |p| p.line());
            format!("line {line}: malformed row: {e}")
        })?;
        let line = rec.position().map_or(0, |p| p.line());
        if rec.len() == 1 && rec.get(0) == Some("") {
            continue; // a blank line
        }
        if rec.len() != names.len() {
            return Err(format!(
                "line {line}: malformed row: {} cells, expected {} (the header's columns {})",
                rec.len(),
                names.len(),
                names.join(",")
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

/// The CSV header's value columns: every name one of the game's `cols`, each once, none
/// missing; returns each column's cell index.
fn csv_columns<'a>(
    names: &'a [String],
    cols: &[&str],
    expected_header: &str,
) -> Result<HashMap<&'a str, usize>, String> {
    if names.len() < 3 || names[..3] != ["demo", "robot", "t"] {
        return Err(format!(
            "line 1: the header must start with demo,robot,t; expected {expected_header}, got {}",
            names.join(",")
        ));
    }
    // Value columns: every name must be one of the game's, each at most once.
    let mut col_of: HashMap<&str, usize> = HashMap::new();
    for (k, name) in names.iter().enumerate().skip(3) {
        if !cols.contains(&name.as_str()) {
            return Err(format!(
                "line 1: unknown column `{name}`; expected the header {expected_header}"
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
fn csv_values(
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
fn assemble_csv(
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

// ---------------------------------------------------------------------------------------
// JSON

fn to_json(scenario: &str, game: &Game, demos: &[Demo]) -> Value {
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

fn json_kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

fn json_array<'a>(v: &'a Value, path: &str, what: &str) -> Result<&'a Vec<Value>, String> {
    v.as_array()
        .ok_or_else(|| format!("{path}: expected {what}, got {}", json_kind(v)))
}

/// An array of `len` rows of `width` finite numbers each, at `path`.
fn json_matrix(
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

fn read_json(text: &str, game: &Game) -> Result<Vec<Demo>, String> {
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

// ---------------------------------------------------------------------------------------
// NumPy

/// Dimensions `(n, mu)` of a homogeneous game (every robot's model has the same state and
/// control names), or a message naming the first robot that differs.
fn homogeneous(game: &Game) -> Result<(usize, usize), String> {
    let first = game.robots.first().ok_or("the game has no robots")?;
    fn names(r: &d3g::Robot) -> (&[&'static str], &[&'static str]) {
        (r.model.state_names(), r.model.control_names())
    }
    match game.robots.iter().position(|r| names(r) != names(first)) {
        None => Ok((first.n(), first.m())),
        Some(i) => {
            let r = &game.robots[i];
            Err(format!(
                "the .npy layout is for homogeneous games only (one state and control layout \
                 for every robot), but robot 0 (`{}`) has states {} and controls {}, robot {i} \
                 (`{}`) has states {} and controls {}; use .npz (padded with NaN), .csv or .json \
                 for this heterogeneous game",
                first.model.name(),
                first.model.state_names().join(","),
                first.model.control_names().join(","),
                r.model.name(),
                r.model.state_names().join(","),
                r.model.control_names().join(",")
            ))
        }
    }
}

fn max_dims(game: &Game) -> (usize, usize) {
    let n = game.robots.iter().map(|r| r.n()).max().unwrap_or(0);
    let mu = game.robots.iter().map(|r| r.m()).max().unwrap_or(0);
    (n, mu)
}

fn npy_to(out: &mut impl std::io::Write, shape: &[u64], data: &[f64]) -> std::io::Result<()> {
    use npyz::WriterBuilder;
    let mut w = npyz::WriteOptions::new()
        .default_dtype()
        .shape(shape)
        .writer(out)
        .begin_nd()?;
    w.extend(data.iter().copied())?;
    w.finish()
}

fn npy_bytes(path: &Path, game: &Game, demos: &[Demo]) -> Result<Vec<u8>> {
    let (n, mu) =
        homogeneous(game).map_err(|e| anyhow!("cannot write `{}`: {e}", path.display()))?;
    let (m, horizon) = (game.robots.len(), game.horizon);
    let mut data = Vec::with_capacity(demos.len() * m * (horizon + 1) * (n + mu));
    for demo in demos {
        for i in 0..m {
            for t in 0..=horizon {
                data.extend_from_slice(&demo.robots[i].states[t]);
                match demo.robots[i].controls.get(t) {
                    Some(u) => data.extend_from_slice(u),
                    None => data.extend(std::iter::repeat_n(f64::NAN, mu)),
                }
            }
        }
    }
    let shape = [demos.len(), m, horizon + 1, n + mu].map(|s| s as u64);
    let mut out = Vec::new();
    npy_to(&mut out, &shape, &data)?;
    Ok(out)
}

fn npz_bytes(game: &Game, demos: &[Demo]) -> Result<Vec<u8>> {
    let (n, mu) = max_dims(game);
    let (m, horizon, dn) = (game.robots.len(), game.horizon, demos.len());
    let pad = |v: &[f64], width: usize, out: &mut Vec<f64>| {
        out.extend_from_slice(v);
        out.extend(std::iter::repeat_n(f64::NAN, width - v.len()));
    };
    let (mut states, mut controls, mut x0) = (Vec::new(), Vec::new(), Vec::new());
    for demo in demos {
        for i in 0..m {
            let tr = &demo.robots[i];
            for x in &tr.states {
                pad(x, n, &mut states);
            }
            for u in &tr.controls {
                pad(u, mu, &mut controls);
            }
            pad(&tr.states[0], n, &mut x0);
        }
    }
    let mut npz = npyz::npz::NpzWriter::new(Cursor::new(Vec::new()));
    let options = npyz::zip::write::FileOptions::default()
        .compression_method(npyz::zip::CompressionMethod::Stored);
    let arrays: [(&str, Vec<usize>, &[f64]); 3] = [
        ("states", vec![dn, m, horizon + 1, n], &states),
        ("controls", vec![dn, m, horizon, mu], &controls),
        ("x0", vec![dn, m, n], &x0),
    ];
    for (name, shape, data) in arrays {
        use npyz::WriterBuilder;
        let shape: Vec<u64> = shape.iter().map(|&s| s as u64).collect();
        let mut w = npz
            .array::<f64>(name, options)?
            .default_dtype()
            .shape(&shape)
            .begin_nd()?;
        w.extend(data.iter().copied())?;
        w.finish()?;
    }
    let cursor = npz.zip_writer().finish()?;
    Ok(cursor.into_inner())
}

fn shape_text(shape: &[u64]) -> String {
    let parts: Vec<String> = shape.iter().map(u64::to_string).collect();
    if parts.len() == 1 {
        format!("({},)", parts[0])
    } else {
        format!("({})", parts.join(", "))
    }
}

/// Reads one float64 array into C order, checking its shape against `expected` (one entry
/// per axis: `Some(len)` or `None` for any) with the axes' names for messages.
fn npy_array<R: std::io::Read>(
    npy: npyz::NpyFile<R>,
    name: &str,
    axes: &[(&str, Option<u64>, String)],
) -> Result<(Vec<u64>, Vec<f64>), String> {
    let shape = npy.shape().to_vec();
    let expected: Vec<String> = axes
        .iter()
        .map(|(a, len, _)| len.map_or_else(|| a.to_string(), |l| l.to_string()))
        .collect();
    let expected = format!("({})", expected.join(", "));
    if shape.len() != axes.len() {
        return Err(format!(
            "array `{name}` has {} axes, shape {}; expected {} axes, shape {expected} ({})",
            shape.len(),
            shape_text(&shape),
            axes.len(),
            axes.iter().map(|a| a.0).collect::<Vec<_>>().join(", ")
        ));
    }
    for (k, ((axis, len, why), &got)) in axes.iter().zip(&shape).enumerate() {
        if let Some(len) = len {
            if got != *len {
                return Err(format!(
                    "array `{name}` has shape {}; axis {k} ({axis}) is {got}, expected {len} ({why})",
                    shape_text(&shape)
                ));
            }
        }
    }
    if shape[0] == 0 {
        return Err(format!(
            "array `{name}` has no demonstrations (shape {})",
            shape_text(&shape)
        ));
    }
    let elements = shape.iter().try_fold(1u64, |a, &b| a.checked_mul(b));
    let Some(elements) = elements.filter(|&e| e <= isize::MAX as u64 / 8) else {
        return Err(format!(
            "array `{name}` has shape {}, too large to be read",
            shape_text(&shape)
        ));
    };
    let dtype = npy.dtype().descr();
    let order = npy.order();
    let reader = npy
        .data::<f64>()
        .map_err(|_| format!("array `{name}` has dtype {dtype}; expected float64 ('<f8')"))?;
    let data: Vec<f64> = reader.collect::<std::io::Result<_>>().map_err(|e| {
        format!("array `{name}`: cannot read the data ({e}); is the file truncated?")
    })?;
    if data.len() as u64 != elements {
        return Err(format!(
            "array `{name}` has {} numbers, its shape {} needs {elements}; is the file truncated?",
            data.len(),
            shape_text(&shape)
        ));
    }
    let data = if order == npyz::Order::Fortran {
        fortran_to_c(&data, &shape)
    } else {
        data
    };
    Ok((shape, data))
}

/// Reorders Fortran-order (column-major) data of `shape` into C (row-major) order.
fn fortran_to_c(data: &[f64], shape: &[u64]) -> Vec<f64> {
    let dims: Vec<usize> = shape.iter().map(|&s| s as usize).collect();
    let mut out = vec![0.0; data.len()];
    let mut idx = vec![0usize; dims.len()];
    for v in out.iter_mut() {
        // `idx` runs through C order; its Fortran offset has the first axis fastest.
        let mut off = 0;
        let mut stride = 1;
        for (k, &d) in dims.iter().enumerate() {
            off += idx[k] * stride;
            stride *= d;
        }
        *v = data[off];
        for k in (0..dims.len()).rev() {
            idx[k] += 1;
            if idx[k] < dims[k] {
                break;
            }
            idx[k] = 0;
        }
    }
    out
}

fn robots_axis(m: usize) -> (&'static str, Option<u64>, String) {
    (
        "robots",
        Some(m as u64),
        format!("the scenario has {}", plural(m, "robot", "robots")),
    )
}

/// Element `[d, i, t, k]` of a 4-axis C-order array of shape `s` (checked by the caller).
fn at(data: &[f64], s: &[u64], d: usize, i: usize, t: usize, k: usize) -> f64 {
    let idx = ((d as u64 * s[1] + i as u64) * s[2] + t as u64) * s[3] + k as u64;
    data[idx as usize]
}

fn element_value(
    name: &str,
    v: f64,
    idx: &str,
    what: String,
    must_be_nan: Option<&str>,
) -> Result<Option<f64>, String> {
    match must_be_nan {
        Some(why) if !v.is_nan() => Err(format!(
            "array `{name}`, element {idx} ({what}) is {v}; expected NaN: {why}"
        )),
        Some(_) => Ok(None),
        None if !v.is_finite() => Err(format!(
            "array `{name}`, element {idx} ({what}) is {v}; expected a finite number"
        )),
        None => Ok(Some(v)),
    }
}

fn read_npy(bytes: &[u8], game: &Game) -> Result<Vec<Demo>, String> {
    let (n, mu) = homogeneous(game)?;
    let (m, horizon) = (game.robots.len(), game.horizon);
    let npy = npyz::NpyFile::new(bytes).map_err(|e| format!("not a NumPy .npy file: {e}"))?;
    let names = game.robots[0].model.state_names();
    let cnames = game.robots[0].model.control_names();
    let axes = [
        ("D", None, String::new()),
        robots_axis(m),
        (
            "T+1",
            Some(horizon as u64 + 1),
            format!("t = 0..={horizon}, the scenario's horizon T = {horizon}"),
        ),
        (
            "n+mu",
            Some((n + mu) as u64),
            format!(
                "states {} then controls {}",
                names.join(", "),
                cnames.join(", ")
            ),
        ),
    ];
    let (shape, data) = npy_array(npy, "demos", &axes)?;
    let mut demos = Vec::new();
    for d in 0..shape[0] as usize {
        let mut demo = Demo {
            robots: vec![
                Trajectory {
                    states: Vec::with_capacity(horizon + 1),
                    controls: Vec::with_capacity(horizon),
                };
                m
            ],
        };
        for i in 0..m {
            for t in 0..=horizon {
                let mut x = Vec::with_capacity(n);
                let mut u = Vec::with_capacity(mu);
                for k in 0..n + mu {
                    let idx = format!("[{d}, {i}, {t}, {k}]");
                    let (what, nan) = if k < n {
                        (
                            format!("demo {d}, robot {i}, t = {t}, state `{}`", names[k]),
                            None,
                        )
                    } else {
                        let what =
                            format!("demo {d}, robot {i}, t = {t}, control `{}`", cnames[k - n]);
                        (
                            what,
                            (t == horizon).then_some("there is no control at the last step t = T"),
                        )
                    };
                    if let Some(v) =
                        element_value("demos", at(&data, &shape, d, i, t, k), &idx, what, nan)?
                    {
                        if k < n {
                            x.push(v);
                        } else {
                            u.push(v);
                        }
                    }
                }
                demo.robots[i].states.push(x);
                if t < horizon {
                    demo.robots[i].controls.push(u);
                }
            }
        }
        demos.push(demo);
    }
    Ok(demos)
}

fn read_npz(bytes: &[u8], game: &Game) -> Result<Vec<Demo>, String> {
    let (n, mu) = max_dims(game);
    let (m, horizon) = (game.robots.len(), game.horizon);
    let mut npz = npyz::npz::NpzArchive::new(Cursor::new(bytes))
        .map_err(|e| format!("not a NumPy .npz (zip) file: {e}"))?;
    let padded = if game.robots.iter().any(|r| r.n() != n || r.m() != mu) {
        ", padded with NaN for robots with fewer"
    } else {
        ""
    };
    let mut get = |name: &str, axes: &[(&str, Option<u64>, String)]| match npz.by_name(name) {
        Ok(Some(npy)) => npy_array(npy, name, axes).map(Some),
        Ok(None) => Ok(None),
        Err(e) => Err(format!("array `{name}`: {e}")),
    };
    let states_axes = [
        ("D", None, String::new()),
        robots_axis(m),
        (
            "T+1",
            Some(horizon as u64 + 1),
            format!("t = 0..={horizon}, the scenario's horizon T = {horizon}"),
        ),
        (
            "n",
            Some(n as u64),
            format!("the largest state dimension{padded}"),
        ),
    ];
    let (sshape, sdata) =
        get("states", &states_axes)?.ok_or("missing array `states` (shape (D, m, T+1, n))")?;
    let dn = sshape[0];
    let controls_axes = [
        ("D", Some(dn), "as in `states`".to_string()),
        robots_axis(m),
        (
            "T",
            Some(horizon as u64),
            format!(
                "t = 0..={}, the scenario's horizon T = {horizon}",
                horizon.saturating_sub(1)
            ),
        ),
        (
            "mu",
            Some(mu as u64),
            format!("the largest control dimension{padded}"),
        ),
    ];
    let (cshape, cdata) =
        get("controls", &controls_axes)?.ok_or("missing array `controls` (shape (D, m, T, mu))")?;
    let x0_axes = [
        ("D", Some(dn), "as in `states`".to_string()),
        robots_axis(m),
        (
            "n",
            Some(n as u64),
            format!("the largest state dimension{padded}"),
        ),
    ];
    let x0 = get("x0", &x0_axes)?;
    let mut demos = Vec::new();
    for d in 0..dn as usize {
        let mut demo = Demo {
            robots: vec![
                Trajectory {
                    states: Vec::with_capacity(horizon + 1),
                    controls: Vec::with_capacity(horizon),
                };
                m
            ],
        };
        for (i, robot) in game.robots.iter().enumerate() {
            let (sn, cn) = (robot.model.state_names(), robot.model.control_names());
            for t in 0..=horizon {
                let mut x = Vec::with_capacity(sn.len());
                for k in 0..n {
                    let what = match sn.get(k) {
                        Some(s) => format!("demo {d}, robot {i}, t = {t}, state `{s}`"),
                        None => format!("demo {d}, robot {i}, t = {t}, padding"),
                    };
                    let nan = (k >= sn.len()).then_some("robot's model has fewer states");
                    let idx = format!("[{d}, {i}, {t}, {k}]");
                    if let Some(v) =
                        element_value("states", at(&sdata, &sshape, d, i, t, k), &idx, what, nan)?
                    {
                        x.push(v);
                    }
                }
                if let Some((xs, xd)) = &x0 {
                    if t == 0 {
                        let s: Vec<usize> = xs.iter().map(|&v| v as usize).collect();
                        for (k, &xk) in x.iter().enumerate() {
                            let v = xd[(d * s[1] + i) * s[2] + k];
                            if v != xk {
                                return Err(format!(
                                    "array `x0`, element [{d}, {i}, {k}] is {v} but `states`[{d}, {i}, 0, {k}] is {xk}; expected x0 = states[:, :, 0, :]"
                                ));
                            }
                        }
                    }
                }
                demo.robots[i].states.push(x);
            }
            for t in 0..horizon {
                let mut u = Vec::with_capacity(cn.len());
                for k in 0..mu {
                    let what = match cn.get(k) {
                        Some(c) => format!("demo {d}, robot {i}, t = {t}, control `{c}`"),
                        None => format!("demo {d}, robot {i}, t = {t}, padding"),
                    };
                    let nan = (k >= cn.len()).then_some("robot's model has fewer controls");
                    let idx = format!("[{d}, {i}, {t}, {k}]");
                    if let Some(v) =
                        element_value("controls", at(&cdata, &cshape, d, i, t, k), &idx, what, nan)?
                    {
                        u.push(v);
                    }
                }
                demo.robots[i].controls.push(u);
            }
        }
        demos.push(demo);
    }
    Ok(demos)
}

#[cfg(test)]
mod tests {
    use super::*;
    use d3g::demo::{generate, DemoSpec};
    use d3g::forward::ForwardSettings;

    fn game() -> Game {
        d3g::scenario::builtin("lq-formation")
            .unwrap()
            .unwrap()
            .game
    }

    fn demos(game: &Game) -> Vec<Demo> {
        let spec = DemoSpec {
            count: 2,
            perturbation: 0.1,
            noise: 0.01,
            seed: 4,
        };
        generate(game, &spec, &ForwardSettings::default()).unwrap()
    }

    fn scratch(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("d3g-demo-io-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn close(a: &[Demo], b: &[Demo]) -> bool {
        let flat = |d: &[Demo]| -> Vec<f64> {
            d.iter()
                .flat_map(|x| &x.robots)
                .flat_map(|tr| tr.states.iter().chain(&tr.controls).flatten().copied())
                .collect()
        };
        let (fa, fb) = (flat(a), flat(b));
        fa.len() == fb.len()
            && fa
                .iter()
                .zip(&fb)
                .all(|(x, y)| (x - y).abs() <= 1e-15 * x.abs().max(1.0))
    }

    #[test]
    fn every_format_round_trips() {
        let g = game();
        let ds = demos(&g);
        let dir = scratch("round-trip");
        for ext in ["csv", "json", "npy", "npz"] {
            let p = dir.join(format!("demos.{ext}"));
            write(&p, "lq-formation", &g, &ds).unwrap();
            let back = read(&p, &g).unwrap();
            assert!(close(&back, &ds), "{ext} does not round-trip");
            if ext != "json" {
                assert_eq!(back, ds, "{ext} is not exact");
            }
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn npz_pads_heterogeneous_games_and_npy_refuses_them() {
        let mut g = game();
        let uni = d3g::model::builtin("planar_quadrotor").unwrap();
        g.robots[1] = {
            let mut r = g.robots[1].clone();
            r.model = uni;
            r
        };
        let ds = vec![Demo {
            robots: g
                .robots
                .iter()
                .map(|r| Trajectory {
                    states: vec![vec![0.5; r.n()]; g.horizon + 1],
                    controls: vec![vec![0.25; r.m()]; g.horizon],
                })
                .collect(),
        }];
        let dir = scratch("hetero");
        let p = dir.join("d.npz");
        write(&p, "x", &g, &ds).unwrap();
        assert_eq!(read(&p, &g).unwrap(), ds);
        let err = write(&dir.join("d.npy"), "x", &g, &ds)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("d.npy") && err.contains("heterogeneous"),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn fortran_order_is_reordered() {
        // shape (2, 3): C order [[0, 1, 2], [3, 4, 5]] stored column-major.
        let f = [0.0, 3.0, 1.0, 4.0, 2.0, 5.0];
        assert_eq!(
            fortran_to_c(&f, &[2, 3]),
            vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
        );
    }

    fn csv_text(g: &Game, ds: &[Demo], name: &str) -> String {
        let dir = scratch(name);
        let p = dir.join("d.csv");
        write(&p, "lq-formation", g, ds).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        text
    }

    /// Replaces line `k` (1-based) of `text` using `f`.
    fn edit_line(text: &str, k: usize, f: impl Fn(&str) -> String) -> String {
        text.lines()
            .enumerate()
            .map(|(j, l)| if j + 1 == k { f(l) } else { l.to_string() })
            .collect::<Vec<_>>()
            .join("\n")
    }

    #[test]
    fn csv_errors_name_the_line_and_what_was_expected() {
        let g = game();
        let ds = demos(&g);
        let text = csv_text(&g, &ds, "csv-errors");
        let err = |t: &str| read_csv(t, &g).unwrap_err();
        // A non-number and a NaN.
        let e = err(&edit_line(&text, 5, |l| {
            let mut c: Vec<&str> = l.split(',').collect();
            c[4] = "abc";
            c.join(",")
        }));
        assert_eq!(e, "line 5, column `py`: `abc` is not a number");
        let e = err(&edit_line(&text, 5, |l| {
            let mut c: Vec<&str> = l.split(',').collect();
            c[3] = "nan";
            c.join(",")
        }));
        assert!(e.contains("line 5, column `px`: nan is not finite"), "{e}");
        // A malformed row (a missing cell).
        let e = err(&edit_line(&text, 7, |l| {
            l.rsplit_once(',').unwrap().0.to_string()
        }));
        assert!(
            e.starts_with("line 7: malformed row: 8 cells, expected 9"),
            "{e}"
        );
        // A robot index out of range.
        let e = err(&edit_line(&text, 3, |l| l.replacen("0,0,", "0,4,", 1)));
        assert!(
            e.starts_with("line 3: robot 4 does not exist; the scenario has 4 robots"),
            "{e}"
        );
        // A duplicate row.
        let e = err(&edit_line(&text, 3, |l| l.replacen("0,0,1,", "0,0,0,", 1)));
        assert!(
            e.contains("line 3: duplicate row for demo 0, robot 0, t = 0 (first at line 2)"),
            "{e}"
        );
        // Missing and unknown columns.
        let e = err(&edit_line(&text, 1, |l| l.replace(",vy", ",vz")));
        assert!(e.starts_with("line 1: unknown column `vz`"), "{e}");
        // A control at t = T.
        let last = 2 + 51 - 1;
        let e = err(&edit_line(&text, last, |l| format!("{l}1.0")));
        assert!(
            e.contains(&format!("line {last}, column `ay`"))
                && e.contains("no control at the last step"),
            "{e}"
        );
    }

    #[test]
    fn csv_shape_errors_say_what_was_expected() {
        let g = game();
        let ds = demos(&g);
        let text = csv_text(&g, &ds, "csv-shape");
        // Three robots instead of four: drop robot 3's rows.
        let three: String = text
            .lines()
            .filter(|l| l.split(',').nth(1).is_none_or(|r| r != "3"))
            .map(|l| format!("{l}\n"))
            .collect();
        let e = read_csv(&three, &g).unwrap_err();
        assert_eq!(
            e,
            "no rows for robot 3: the file has 3 robots, the scenario has 4 robots"
        );
        // A shorter horizon: drop t = 50.
        let short: String = text
            .lines()
            .filter(|l| l.split(',').nth(2).is_none_or(|t| t != "50"))
            .map(|l| format!("{l}\n"))
            .collect();
        let e = read_csv(&short, &g).unwrap_err();
        assert!(
            e.contains("demo 0, robot 0: rows stop at t = 49; expected t = 0..=50"),
            "{e}"
        );
        // A longer one.
        let e = read_csv(&format!("{text}0,0,51,0,0,0,0,,\n"), &g).unwrap_err();
        assert!(e.contains("t = 51 is beyond the horizon"), "{e}");
        assert!(read_csv("", &g).unwrap_err().contains("empty"));
    }

    #[test]
    fn json_and_numpy_errors_name_the_place() {
        let g = game();
        let ds = demos(&g);
        let mut v = to_json("lq-formation", &g, &ds);
        v["demos"][1]["robots"][2]["states"][13][1] = Value::Null;
        let e = read_json(&v.to_string(), &g).unwrap_err();
        assert_eq!(
            e,
            "demos[1].robots[2].states[13][1] (`py`): expected a finite number, got null"
        );
        let mut v = to_json("lq-formation", &g, &ds);
        v["demos"][0]["robots"].as_array_mut().unwrap().pop();
        v.as_object_mut().unwrap().remove("robots");
        let e = read_json(&v.to_string(), &g).unwrap_err();
        assert_eq!(e, "demos[0].robots: 3 robots, the scenario has 4 robots");
        let mut v = to_json("lq-formation", &g, &ds);
        v["demos"][0]["robots"][0]["controls"][3] = json!([1.0]);
        let e = read_json(&v.to_string(), &g).unwrap_err();
        assert_eq!(
            e,
            "demos[0].robots[0].controls[3]: 1 numbers, expected 2 (ax, ay)"
        );
        assert!(read_json("{", &g)
            .unwrap_err()
            .starts_with("malformed JSON"));

        // npy: wrong horizon, NaN state.
        let dir = scratch("npy-errors");
        let p = dir.join("d.npy");
        write(&p, "lq-formation", &g, &ds).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        let mut short = g.clone();
        short.horizon = 40;
        let e = read_npy(&bytes, &short).unwrap_err();
        assert!(e.contains("axis 2 (T+1) is 51, expected 41"), "{e}");
        let mut bad = ds.clone();
        bad[1].robots[2].states[7][3] = f64::NAN;
        write(&p, "lq-formation", &g, &bad).unwrap();
        let e = read_npy(&std::fs::read(&p).unwrap(), &g).unwrap_err();
        assert!(
            e.contains("element [1, 2, 7, 3] (demo 1, robot 2, t = 7, state `vy`) is NaN"),
            "{e}"
        );
        let q = dir.join("d.npz");
        write(&q, "lq-formation", &g, &ds).unwrap();
        let mut three = g.clone();
        three.robots.pop();
        let e = read_npz(&std::fs::read(&q).unwrap(), &three).unwrap_err();
        assert!(
            e.contains("array `states` has shape (2, 4, 51, 4); axis 1 (robots) is 4, expected 3"),
            "{e}"
        );
        let e = read_npy(b"garbage", &g).unwrap_err();
        assert!(e.starts_with("not a NumPy .npy file"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
