//! `d3g run SCENARIO` and `d3g run all`: the paper's experiment pipeline.
//!
//! Demonstrations from the true parameters (with noise), learning from the scenario's
//! `init`, the table of true/initial/learned values, then the `[generalize]` scene solved
//! with the learned parameters; everything into `out/<scenario>/`: learn.png,
//! generalize.png, loss.png, motion.gif, report.json (plus the learning files of
//! `d3g learn`). `all` runs the built-in experiments two at a time and writes
//! out/summary.md.

use crate::demo_io;
use crate::figures::{motion_frames, payload_track};
use crate::io::{write_atomic, write_json};
use crate::learn_cmd::{generate_demos, learn, logln, out_dir, preflight, RunArgs};
use crate::learn_out::{write_learning, FitFigure, Summary};
use crate::load::{load, Loaded};
use crate::outdir::{interrupted, scenario_input, OutputDir};
use crate::output::solution_scene;
use crate::plot::{animate, plot_trajectories};
use crate::Verdict;
use anyhow::{anyhow, Context, Result};
use d3g::learn::StopReason;
use d3g::pipeline::experiment::{generated_source, reproduced, Generalized};
use d3g::pipeline::report::{stop_name, Times};
use d3g::pipeline::{generalize, Experiment, Report, EXPERIMENTS};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

/// Runs `d3g run`.
pub fn run(args: &RunArgs) -> Result<Verdict> {
    if args.scenario == "all" {
        return run_all(args);
    }
    let loaded = load(&args.scenario)?;
    let (report, summary) = run_one(&loaded, args, &out_dir(&args.out, &loaded), !args.quiet)?;
    summary.print(args.quiet);
    Ok(report_verdict(&report))
}

fn report_verdict(report: &Report) -> Verdict {
    Verdict::of(
        report.learning.stop == stop_name(StopReason::Interrupted),
        report.converged,
    )
}

/// One experiment into the folder `target` (written as a set); returns the report and the
/// text to print.
fn run_one(
    loaded: &Loaded,
    args: &RunArgs,
    target: &Path,
    progress: bool,
) -> Result<(Report, Summary)> {
    let t_total = Instant::now();
    let loaded = &args.learn.with_overrides(loaded)?;
    let inputs: Vec<_> = scenario_input(&args.scenario).into_iter().collect();
    let dir = OutputDir::begin(target, &inputs, args.force)?;
    preflight(loaded)?;
    let out = dir.path();
    let sc = &loaded.scenario;
    let origin = loaded.origin.as_str();
    let spec = args.generate.spec(sc);
    let t = Instant::now();
    let demos = generate_demos(loaded, &spec)?;
    let demo_seconds = t.elapsed().as_secs_f64();
    demo_io::write(&out.join("demos.csv"), &sc.name, &sc.game, &demos)?;
    let demo_file = target.join("demos.csv");
    let source = generated_source(&spec, Some(demo_file.display().to_string()));
    let t = Instant::now();
    let fit = FitFigure {
        png: "learn.png",
        svg: "learn.svg",
        footprints: true,
        progress,
    };
    let mut learned = learn(loaded, demos, source, &args.learn, progress)?;
    let mut summary = write_learning(loaded, &mut learned, &dir, &["demos.csv"], fit)?;
    let log = &mut summary.log;
    let learn_seconds = t.elapsed().as_secs_f64();
    let mut files = learned.record.files.clone();

    let reproduced = reproduced(sc, &learned).map_err(|e| anyhow!("{origin}: {e}"))?;
    logln!(log, "  reproduced motion: {}", reproduced.line());

    // After Ctrl-C the learning results are written; the generalisation is skipped.
    let generalized = if interrupted() {
        None
    } else {
        generalize(sc, &learned.result.params).map_err(|e| anyhow!("{origin}: {e}"))?
    };
    let mut plot_seconds = 0.0;
    if let Some(g) = &generalized {
        if !g.solution.status.is_converged() {
            summary.warnings.push(format!(
                "warning: {origin}: the generalisation solve did not converge ({}); files written anyway",
                g.solution.status
            ));
        }
        let t = Instant::now();
        draw_generalization(&sc.name, g, out)?;
        plot_seconds = t.elapsed().as_secs_f64();
        files.extend(["generalize.png", "generalize.svg", "motion.gif"].map(String::from));
        logln!(
            log,
            "  generalisation ({} robots, {}): {} in {:.2} s; {}",
            g.game.robots.len(),
            g.solution.solver.name(),
            g.solution.status,
            g.report.seconds,
            g.report.motion.line()
        );
    }
    if let (true, Some(g)) = (args.drive, &generalized) {
        logln!(log, "  {}", drive_generalization(&sc.name, &g.game, out)?);
        files.extend(crate::drive_cmd::DRIVE_FILES.map(String::from));
    }
    files.push("report.json".into());
    let times = Times {
        demos: demo_seconds,
        learning: learn_seconds,
        generalize: generalized.as_ref().map_or(0.0, |g| g.report.seconds),
        plots: plot_seconds,
        total: t_total.elapsed().as_secs_f64(),
    };
    let experiment_generalized = generalized.is_some();
    let experiment = Experiment {
        learned,
        reproduced,
        generalized,
        times,
    };
    let report = experiment.report(origin, files);
    write_json(&out.join("report.json"), &report)?;
    dir.commit()?;
    let log = &mut summary.log;
    let t = &report.times;
    // Only what this run wrote: no generalisation files after Ctrl-C or without a scene.
    let also = if experiment_generalized {
        "generalize.png, motion.gif, report.json"
    } else {
        "report.json"
    };
    logln!(
        log,
        "  total {:.2} s (demos {:.2} s, learning {:.2} s, generalisation {:.2} s, plots {:.2} s); also wrote: {also}",
        t.total,
        t.demos,
        t.learning,
        t.generalize,
        t.plots
    );
    Ok((report, summary))
}

/// `run --drive`: the generalisation scene driven with the learned game in a noisy,
/// mismatched plant; the drive's files into `out`; returns the summary line.
fn drive_generalization(name: &str, game: &d3g::Game, out: &Path) -> Result<String> {
    let options = d3g::drive::DriveOptions {
        horizon: d3g::drive::HorizonRule::Fixed(game.horizon),
        plant: d3g::drive::PlantOptions {
            noise: 0.01,
            mismatch: 0.1,
            seed: 1,
            ..Default::default()
        },
        ..Default::default()
    };
    let run = d3g::drive::drive(game, &options).map_err(|e| anyhow!("{name}: drive: {e}"))?;
    crate::drive_cmd::write_files(out, name, game, &run)?;
    let m = &run.metrics;
    let (worst, open) = m.worst_final_errors();
    Ok(format!(
        "drive ({} robots, horizon {}, 1 cm noise, 10 % mismatch): {} steps, goals {}, worst final error {worst:.3} m (open loop {open:.3} m), {} collisions, re-plan p99 {:.1} ms",
        game.robots.len(),
        m.horizon,
        m.steps,
        if m.executed.all_goals_reached { "reached" } else { "not all reached" },
        m.executed.collisions,
        m.solve_ms.p99
    ))
}

/// generalize.png/.svg (the payload's path drawn where there is one) and motion.gif.
fn draw_generalization(name: &str, g: &Generalized, out: &Path) -> Result<()> {
    let (game, motion) = (&g.game, &g.motion);
    let title = format!(
        "{name}: generalisation with the learned game ({} robots)",
        game.robots.len()
    );
    let mut scene = solution_scene(game, motion, title);
    scene.tracks.extend(payload_track(game, motion));
    for n in ["generalize.png", "generalize.svg"] {
        plot_trajectories(&out.join(n), &scene).with_context(|| format!("plotting {n}"))?;
    }
    let frames = motion_frames(game, motion, name);
    let delay =
        (1000.0 * game.dt * game.horizon as f64 / frames.len() as f64).clamp(40.0, 500.0) as u32;
    animate(&out.join("motion.gif"), &frames, delay).context("writing motion.gif")
}

/// `d3g run all`: the built-in experiments, two at a time (the machine has 2 cores), each
/// into out/<name>/ (or DIR/<name>/ with --out DIR); then DIR/summary.md.
fn run_all(args: &RunArgs) -> Result<Verdict> {
    let root = args.out.clone().unwrap_or_else(|| PathBuf::from("out"));
    // summary.md is a set of its own kind in the root, beside the experiments' folders.
    let summary_dir = OutputDir::begin_kind(&root, &[], "summary", args.force)?;
    let t0 = Instant::now();
    let next = Mutex::new(0usize);
    let results: Mutex<Vec<(usize, Result<Report>)>> = Mutex::new(Vec::new());
    let workers = std::thread::available_parallelism()
        .map_or(2, |n| n.get())
        .clamp(1, 2);
    std::thread::scope(|s| {
        for _ in 0..workers {
            s.spawn(|| loop {
                let k = {
                    let mut n = next.lock().unwrap_or_else(|e| e.into_inner());
                    let k = *n;
                    *n += 1;
                    k
                };
                let Some(name) = EXPERIMENTS.get(k) else {
                    break;
                };
                if interrupted() {
                    break;
                }
                let out = root.join(name);
                let res = load(name).and_then(|loaded| run_one(&loaded, args, &out, false));
                let res = match res {
                    Ok((report, summary)) => {
                        summary.print(args.quiet);
                        Ok(report)
                    }
                    Err(e) => {
                        eprintln!("error: {name}: {e:#}");
                        Err(e)
                    }
                };
                results
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .push((k, res));
            });
        }
    });
    let mut results = results.into_inner().unwrap_or_else(|e| e.into_inner());
    results.sort_by_key(|(k, _)| *k);
    let seconds = t0.elapsed().as_secs_f64();
    let summary = summary_markdown(&results, seconds);
    write_atomic(&summary_dir.path().join("summary.md"), summary.as_bytes())?;
    summary_dir.commit()?;
    let path = root.join("summary.md");
    if !args.quiet {
        println!(
            "all {} experiments in {seconds:.1} s (wall clock, {workers} at a time); wrote {}",
            EXPERIMENTS.len(),
            path.display()
        );
    }
    let failed: Vec<&str> = results
        .iter()
        .filter(|(_, r)| r.is_err())
        .map(|(k, _)| EXPERIMENTS[*k])
        .collect();
    if !failed.is_empty() {
        anyhow::bail!("experiments failed: {}", failed.join(", "));
    }
    Ok(results
        .iter()
        .filter_map(|(_, r)| r.as_ref().ok())
        .map(report_verdict)
        .fold(
            if results.len() < EXPERIMENTS.len() {
                Verdict::Interrupted
            } else {
                Verdict::Converged
            },
            Verdict::and,
        ))
}

fn yes_no(b: bool) -> &'static str {
    if b {
        "yes"
    } else {
        "**no**"
    }
}

/// out/summary.md: one row per experiment.
fn summary_markdown(results: &[(usize, Result<Report>)], seconds: f64) -> String {
    let mut s = String::new();
    logln!(s, "# d3g experiments\n");
    logln!(
        s,
        "`d3g run all`: {} experiments in {seconds:.1} s wall clock (two at a time). Per-scenario \
         files in `<scenario>/`; every number below is in its `report.json`.\n",
        results.len()
    );
    logln!(
        s,
        "| scenario | robots (learn → generalise) | loss drop | max param. error | iterations | closest pair − footprints (m) | obstacle clearance (m) | payload height (m) | formation error at goal (m) | order swaps | collision-free | converged | time (s) |"
    );
    logln!(s, "|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for (k, r) in results {
        let name = EXPERIMENTS[*k];
        let Ok(r) = r else {
            logln!(s, "| {name} | failed (see the log) | | | | | | | | | | | |");
            continue;
        };
        let m = r
            .learning
            .parameters
            .iter()
            .map(|p| p.robot)
            .max()
            .map_or(0, |v| v + 1);
        let g = r.generalize.as_ref();
        let motion = g.map(|g| &g.motion).unwrap_or(&r.reproduced);
        let opt = |v: Option<f64>| v.map_or("–".to_string(), |v| format!("{v:.3}"));
        logln!(
            s,
            "| {name} | {m} → {} | {:.3e} | {:.2e} | {} | {} | {} | {} | {} | {} | {} | {} | {:.1} |",
            g.map_or("–".to_string(), |g| g.robots.to_string()),
            r.loss_drop,
            r.max_relative_error,
            r.learning.iterations,
            opt(motion.closest_pair.map(|p| p.margin)),
            opt(motion.obstacle_clearance.map(|c| c.clearance)),
            opt(motion.payload.map(|p| p.height)),
            opt(motion.formation_error.map(|f| f.max)),
            motion.order_swaps.len(),
            yes_no(motion.collision_free && motion.outside_obstacles),
            yes_no(r.converged),
            r.times.total
        );
    }
    logln!(
        s,
        "\nMotion columns are the generalisation run's (the reproduced motion's where a scenario has none)."
    );
    s
}
