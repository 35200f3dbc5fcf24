//! The trajectory table (`robot,t,<columns>`), shared by demonstration CSV files and the
//! CLI's trajectory.csv.

use d3g::{Game, Trajectory};

/// A number as a CSV cell: the shortest text that reads back to the same `f64`.
pub fn cell(v: f64) -> String {
    format!("{v:?}")
}

/// The value columns of a game's trajectory table: the union of the models' state names
/// (first-seen order over the robots), then the union of their control names that are not
/// already columns. For a homogeneous game: the model's state names, then its control names.
pub fn columns(game: &Game) -> Vec<&'static str> {
    let mut cols: Vec<&'static str> = Vec::new();
    for names in game
        .robots
        .iter()
        .map(|r| r.model.state_names())
        .chain(game.robots.iter().map(|r| r.model.control_names()))
    {
        for &n in names {
            if !cols.contains(&n) {
                cols.push(n);
            }
        }
    }
    cols
}

/// The trajectory table: header `robot,t,<columns>` and one row per robot and time step
/// `t = 0..=T`. Cells of quantities a robot's model lacks are empty, and so are the controls
/// at `t = T`.
pub fn trajectory_table(game: &Game, trajs: &[Trajectory]) -> (Vec<String>, Vec<Vec<String>>) {
    let cols = columns(game);
    let mut header = vec!["robot".to_string(), "t".to_string()];
    header.extend(cols.iter().map(|c| c.to_string()));
    let mut rows = Vec::new();
    for (i, (robot, tr)) in game.robots.iter().zip(trajs).enumerate() {
        let (sn, cn) = (robot.model.state_names(), robot.model.control_names());
        for (t, x) in tr.states.iter().enumerate() {
            let mut row = vec![i.to_string(), t.to_string()];
            for c in &cols {
                let v = match (
                    sn.iter().position(|n| n == c),
                    cn.iter().position(|n| n == c),
                ) {
                    (Some(k), _) => x.get(k).copied(),
                    (None, Some(k)) => tr.controls.get(t).and_then(|u| u.get(k)).copied(),
                    (None, None) => None,
                };
                row.push(v.map(cell).unwrap_or_default());
            }
            rows.push(row);
        }
    }
    (header, rows)
}

/// The table of a drive (`executed.csv`): one row per robot and control step with the
/// measured state under the trajectory table's column names, the applied control, the
/// true state (`true_<name>`), the re-plan's compute time, rounds and status.
pub fn executed_table(
    game: &Game,
    records: &[d3g::drive::StepRecord],
) -> (Vec<String>, Vec<Vec<String>>) {
    let cols = columns(game);
    let mut header = vec!["robot".to_string(), "t".to_string()];
    header.extend(cols.iter().map(|c| c.to_string()));
    let mut states: Vec<&'static str> = Vec::new();
    for r in &game.robots {
        for &n in r.model.state_names() {
            if !states.contains(&n) {
                states.push(n);
            }
        }
    }
    header.extend(states.iter().map(|s| format!("true_{s}")));
    header.extend(["solve_ms", "rounds", "status"].map(String::from));
    let rows = records
        .iter()
        .map(|rec| {
            let model = &game.robots[rec.robot].model;
            let (sn, cn) = (model.state_names(), model.control_names());
            let mut row = vec![rec.robot.to_string(), rec.step.to_string()];
            for c in &cols {
                let v = match (
                    sn.iter().position(|n| n == c),
                    cn.iter().position(|n| n == c),
                ) {
                    (Some(k), _) => rec.measured.get(k).copied(),
                    (None, Some(k)) => rec.control.get(k).copied(),
                    (None, None) => None,
                };
                row.push(v.map(cell).unwrap_or_default());
            }
            for s in &states {
                let v = sn
                    .iter()
                    .position(|n| n == s)
                    .and_then(|k| rec.state.get(k));
                row.push(v.copied().map(cell).unwrap_or_default());
            }
            row.push(format!("{:.3}", rec.solve_ms));
            row.push(rec.rounds.to_string());
            row.push(rec.status.clone());
            row
        })
        .collect();
    (header, rows)
}
