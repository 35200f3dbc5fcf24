//! `d3g bench drive`: the receding-horizon controller's re-plan time per control step and
//! its closed-loop real-time factor, per workload and replanner (the workloads are
//! `d3g_bench::drive`'s); writes DIR/drive.csv, drive.json (rows and machine) and drive.txt.

use super::{at_least_one, command_line, load_average, write_rows, Machine};
use crate::io::{ensure_dir, write_atomic, write_json};
use anyhow::{anyhow, bail, Context, Result};
use clap::Args;
use d3g::drive::Replanner;
use d3g_bench::drive::{drive_row, DriveRow, Workload, HORIZON, MISMATCH, NOISE};
use serde::Serialize;
use std::path::PathBuf;

/// Options of `d3g bench drive`.
#[derive(Debug, Args)]
pub struct DriveBenchArgs {
    /// Workloads, comma-separated: swap (6 robots, 10 Hz), swap16, grid64 [default: all].
    #[arg(long, value_delimiter = ',', value_parser = super::parse_with::<Workload>)]
    pub workloads: Vec<Workload>,
    /// Replanners, comma-separated: best-response, local, newton [default: all].
    #[arg(long, value_delimiter = ',', value_parser = super::parse_with::<Replanner>)]
    pub replanners: Vec<Replanner>,
    /// Drives per row (the medians are reported).
    #[arg(long, value_parser = at_least_one, default_value_t = 3)]
    pub repeats: usize,
    /// Cap on the control steps of every drive [default: until every goal is reached, at
    /// most 2 T; grid64 at most GRID64_STEPS].
    #[arg(long, value_name = "N", value_parser = at_least_one)]
    pub steps: Option<usize>,
    /// The diametral 16-robot swap.
    #[arg(long, value_name = "FILE", default_value = "bench/swap16.toml")]
    pub swap16: PathBuf,
    /// Output directory.
    #[arg(short = 'o', long, value_name = "DIR", default_value = "bench")]
    pub out: PathBuf,
}

/// The default step cap of the 64-robot grid, where a whole drive of every replanner
/// would take too long for one benchmark run on a 2-core machine.
pub const GRID64_STEPS: usize = 20;

#[derive(Serialize)]
struct Report<'a> {
    command: String,
    machine: &'a Machine,
    protocol: String,
    rows: &'a [DriveRow],
    notes: &'a [String],
    load_average_at_end: Option<[f64; 3]>,
}

fn protocol() -> String {
    format!(
        "d3g::drive::drive in process, one fiber per robot run one after the other \
         (Execution::Sequential); fixed re-plan horizon {HORIZON} steps, warm starts shifted \
         from the last plan, tolerance 1e-8, best-response colored sweep, at most 200 rounds; \
         plant: 10 sub-steps, process noise {NOISE} m, mismatch {MISMATCH}, actuator limits, \
         seed 0, arrived robots park; per-robot re-plan time = that robot's own compute in a \
         step (newton: the central solve's wall time, given to every robot), steps 1.. (step \
         0 is the cold initial plan, reported apart); p50/p95/p99/max over every robot and \
         step of a run, then the median over the runs; real-time factor = scenario seconds \
         driven / wall seconds of the loop (the drive less the initial plan); parallel \
         real-time factor = scenario seconds / sum over steps of the slowest robot's re-plan"
    )
}

/// Runs `d3g bench drive`.
pub fn drive(args: &DriveBenchArgs) -> Result<()> {
    let workloads = if args.workloads.is_empty() {
        Workload::ALL.to_vec()
    } else {
        args.workloads.clone()
    };
    let replanners = if args.replanners.is_empty() {
        Replanner::ALL.to_vec()
    } else {
        args.replanners.clone()
    };
    if workloads.is_empty() || replanners.is_empty() {
        bail!("nothing to benchmark: give at least one workload and one replanner");
    }
    let machine = Machine::describe();
    let swap16 = if workloads.contains(&Workload::Swap16) {
        let p = &args.swap16;
        let text =
            std::fs::read_to_string(p).with_context(|| format!("cannot read `{}`", p.display()))?;
        Some((text, p.display().to_string()))
    } else {
        None
    };
    let (mut rows, mut notes) = (Vec::new(), Vec::new());
    for &w in &workloads {
        let game = w
            .game(swap16.as_ref().map(|(t, o)| (t.as_str(), o.as_str())))
            .map_err(|e| anyhow!("{e}"))?;
        let steps = match (args.steps, w) {
            (Some(s), _) => Some(s),
            (None, Workload::Grid64) => {
                notes.push(format!(
                    "grid64 is capped at {GRID64_STEPS} control steps (--steps N to change): \
                     a whole drive of 64 robots per replanner and repeat takes too long here"
                ));
                Some(GRID64_STEPS)
            }
            (None, _) => None,
        };
        for &r in &replanners {
            let row = drive_row(w, &game, r, steps, args.repeats).map_err(|e| anyhow!("{e}"))?;
            eprintln!(
                "bench drive: {} {}: p50 {:.2} ms, p99 {:.2} ms, real-time factor {:.2} ({} steps)",
                row.workload,
                row.replanner,
                row.p50_ms,
                row.p99_ms,
                row.real_time_factor,
                row.steps
            );
            rows.push(row);
        }
    }
    write_files(args, &machine, &rows, &notes)
}

/// drive.csv, drive.json and drive.txt into the output directory, each atomically; the
/// table printed.
fn write_files(
    args: &DriveBenchArgs,
    machine: &Machine,
    rows: &[DriveRow],
    notes: &[String],
) -> Result<()> {
    let dir = &args.out;
    ensure_dir(dir)?;
    write_rows(&dir.join("drive.csv"), rows)?;
    write_json(
        &dir.join("drive.json"),
        &Report {
            command: command_line(),
            machine,
            protocol: protocol(),
            rows,
            notes,
            load_average_at_end: load_average(),
        },
    )?;
    let text = table(rows, machine, notes);
    write_atomic(&dir.join("drive.txt"), text.as_bytes())?;
    print!("{text}");
    println!(
        "wrote {}, {}, {}",
        dir.join("drive.csv").display(),
        dir.join("drive.json").display(),
        dir.join("drive.txt").display()
    );
    Ok(())
}

/// The printed (and `drive.txt`) table.
fn table(rows: &[DriveRow], machine: &Machine, notes: &[String]) -> String {
    let mut s = format!(
        "Driving: per-robot re-plan time per control step (ms, medians over runs)\n\
         machine: {}\n",
        machine.summary()
    );
    s += &format!(
        "{:<8} {:>6} {:<13} {:>5} {:>8} {:>8} {:>8} {:>8} {:>7} {:>9} {:>7} {:>6} {:>6} {:>6}\n",
        "workload",
        "robots",
        "replanner",
        "steps",
        "p50",
        "p95",
        "p99",
        "max",
        "target",
        "msg/step",
        "misses",
        "rtf",
        "rtf-par",
        "goals"
    );
    for r in rows {
        let target = format!("≤{}", r.target_p99_ms);
        s += &format!(
            "{:<8} {:>6} {:<13} {:>5} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>7} {:>9.0} {:>7} {:>6.2} {:>6.2} {:>6}\n",
            r.workload,
            r.robots,
            r.replanner,
            r.steps,
            r.p50_ms,
            r.p95_ms,
            r.p99_ms,
            r.max_ms,
            target,
            r.messages_per_step,
            r.misses,
            r.real_time_factor,
            r.parallel_real_time_factor,
            if r.all_goals_reached { "yes" } else { "no" }
        );
    }
    s += "rtf: scenario s / wall s of the in-process loop (robots one after the other); \
          rtf-par: with the robots computing in parallel (messages free)\n";
    for n in notes {
        s += &format!("note: {n}\n");
    }
    s
}
