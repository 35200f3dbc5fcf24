//! The record files of a learning run that the command-line tool (`d3g learn`, `d3g run`)
//! and the Python package (`d3g.run(out=...)`) both write: history.csv, and the pretty JSON
//! of learn.json and report.json. One encoder each, so the two write the same bytes.

use crate::table::cell;
use d3g::learn::IterationRecord;
use d3g::Game;
use serde::Serialize;

/// The history table: header `iter,total,loss_<i>…,r<i>.<parameter>…,
/// grad.r<i>.<parameter>…,forward_seconds,backward_seconds,messages,bytes,forward_status,
/// backward_status` (the learnable parameters only; `grad.` is the update's gradient
/// dL/dθ there) and one row per record.
pub fn history_table(game: &Game, history: &[IterationRecord]) -> (Vec<String>, Vec<Vec<String>>) {
    let m = game.robots.len();
    let learnable: Vec<(usize, usize, String)> = game
        .robots
        .iter()
        .enumerate()
        .flat_map(|(i, r)| {
            r.params
                .iter()
                .enumerate()
                .filter(|(_, p)| p.learnable)
                .map(move |(k, p)| (i, k, format!("r{i}.{}", p.name)))
        })
        .collect();
    let mut header = vec!["iter".to_string(), "total".to_string()];
    header.extend((0..m).map(|i| format!("loss_{i}")));
    header.extend(learnable.iter().map(|(_, _, n)| n.clone()));
    header.extend(learnable.iter().map(|(_, _, n)| format!("grad.{n}")));
    header.extend(
        [
            "forward_seconds",
            "backward_seconds",
            "messages",
            "bytes",
            "forward_status",
            "backward_status",
        ]
        .map(String::from),
    );
    let rows = history
        .iter()
        .map(|h| {
            let mut row = vec![h.iter.to_string(), cell(h.total)];
            row.extend(h.losses.iter().map(|&l| cell(l)));
            row.extend(learnable.iter().map(|&(i, k, _)| cell(h.params[i][k])));
            row.extend(learnable.iter().map(|&(i, k, _)| {
                cell(
                    h.grads
                        .get(i)
                        .and_then(|g| g.get(k))
                        .copied()
                        .unwrap_or(f64::NAN),
                )
            }));
            row.extend([
                cell(h.forward_seconds),
                cell(h.backward_seconds),
                h.messages.to_string(),
                h.bytes.to_string(),
                h.forward_status.name().to_string(),
                h.backward_status.name().to_string(),
            ]);
            row
        })
        .collect();
    (header, rows)
}

/// The bytes of history.csv: [`history_table`] as CSV.
pub fn history_csv(game: &Game, history: &[IterationRecord]) -> Result<Vec<u8>, String> {
    let (header, rows) = history_table(game, history);
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(&header).map_err(|e| e.to_string())?;
    for row in &rows {
        w.write_record(row).map_err(|e| e.to_string())?;
    }
    w.into_inner().map_err(|e| e.error().to_string())
}

/// A record as the JSON files hold it: pretty-printed, with a final newline.
pub fn json_bytes<T: Serialize + ?Sized>(value: &T) -> Result<Vec<u8>, String> {
    let mut bytes = serde_json::to_vec_pretty(value).map_err(|e| e.to_string())?;
    bytes.push(b'\n');
    Ok(bytes)
}
