//! `d3g run SCENARIO` and `d3g run all`: the paper's experiment pipeline.
//!
//! Demonstrations from the true parameters (with noise), learning from the scenario's
//! `init`, the table of true/initial/learned values, then the `[generalize]` scene solved
//! with the learned parameters; everything into `out/<scenario>/`: learn.png,
//! generalize.png, loss.png, motion.gif, report.json (plus the learning files of
//! `d3g learn`). `all` runs the built-in experiments two at a time and writes
//! out/summary.md.

use crate::demo_io;
use crate::io::{ensure_dir, write_atomic, write_json};
use crate::learn_cmd::{
    generate_demos, learn_and_write, logln, out_dir, status_name, DemoSource, FitFigure,
    GeneratedRecord, LearnRecord, RunArgs,
};
use crate::load::{load, Loaded};
use crate::output::{solution_scene, trajectories, Trajectory};
use crate::plot::{animate, fitted_bounds, plot_trajectories, LineKind, Pose, Scene, Track};
use anyhow::{anyhow, Context, Result};
use d3g::forward::{self, ForwardSettings, SolverKind, Status, Sweep};
use d3g::metrics::{
    closest_pair, formation_error, obstacle_clearance, order_swaps, payload_low, ClosestPair,
    FormationError, ObstacleClearance, PayloadLow,
};
use d3g::Game;
use plotters::style::RGBColor;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

/// The built-in experiments `d3g run all` runs (the paper's four and the authors'
/// quadrotor example).
pub const EXPERIMENTS: &[&str] = &[
    "swap",
    "formation-gap",
    "payload",
    "formation-hetero",
    "quadrotor-line",
];

/// Frames of motion.gif (at most; fewer for short horizons).
const GIF_FRAMES: usize = 36;

/// Measures of one motion (the reproduced demonstration or the generalisation run).
#[derive(Debug, Clone, Serialize)]
pub struct MotionReport {
    /// Forward solver status.
    pub status: String,
    /// Closest approach of two robots, against their footprints.
    pub closest_pair: Option<ClosestPair>,
    /// Every pairwise distance stayed above the sum of the two footprint radii.
    pub collision_free: bool,
    /// Smallest clearance from a footprint to an obstacle's rim.
    pub obstacle_clearance: Option<ObstacleClearance>,
    /// Every robot stayed outside every obstacle.
    pub outside_obstacles: bool,
    /// Lowest payload height (scenarios with a payload).
    pub payload: Option<PayloadLow>,
    /// The payload stayed above its clearance.
    pub payload_clear: Option<bool>,
    /// Formation error at the last step (scenarios with a formation term).
    pub formation_error: Option<FormationError>,
    /// Robot pairs whose order across the direction of travel changed.
    pub order_swaps: Vec<[usize; 2]>,
}

impl MotionReport {
    fn new(game: &Game, trajs: &[Trajectory], status: Status) -> Self {
        let states: Vec<Vec<Vec<f64>>> = trajs.iter().map(|t| t.states.clone()).collect();
        let pair = closest_pair(game, &states);
        let clearance = obstacle_clearance(game, &states);
        let payload = payload_low(game, &states);
        MotionReport {
            status: status_name(status),
            collision_free: pair.is_none_or(|p| p.margin > 0.0),
            closest_pair: pair,
            outside_obstacles: clearance.is_none_or(|c| c.clearance > 0.0),
            obstacle_clearance: clearance,
            payload_clear: payload.map(|p| p.height > p.clearance),
            payload,
            formation_error: formation_error(game, &states),
            order_swaps: order_swaps(game, &states),
        }
    }

    /// One line for the printed summary.
    fn line(&self) -> String {
        let mut parts = Vec::new();
        if let Some(p) = self.closest_pair {
            parts.push(format!(
                "closest pair {:.3} m vs footprints {:.3} m (robots {}-{}, t = {})",
                p.distance, p.footprints, p.robots[0], p.robots[1], p.t
            ));
        }
        if let Some(c) = self.obstacle_clearance {
            parts.push(format!("obstacle clearance {:.3} m", c.clearance));
        }
        if let Some(p) = self.payload {
            parts.push(format!(
                "payload height ≥ {:.3} m (clearance {:.3} m)",
                p.height, p.clearance
            ));
        }
        if let Some(f) = self.formation_error {
            parts.push(format!("formation error at goal {:.3} m (max)", f.max));
        }
        parts.push(format!("order swaps {}", self.order_swaps.len()));
        parts.join("; ")
    }
}

/// The generalisation run.
#[derive(Debug, Clone, Serialize)]
pub struct GeneralizeReport {
    /// What the new scene tests.
    pub description: String,
    /// Robots in the new scene.
    pub robots: usize,
    /// Horizon of the new scene.
    pub horizon: usize,
    /// How learned values were carried over.
    pub mapping: String,
    /// Per robot, the parameter values it used.
    pub params: Vec<Vec<(String, f64)>>,
    /// Forward solver.
    pub solver: String,
    /// Solver iterations or rounds.
    pub iterations: usize,
    /// Final ||K||∞.
    pub residual: f64,
    /// Solve time (s).
    pub seconds: f64,
    /// Measures of the motion.
    pub motion: MotionReport,
}

/// Wall-clock times of the pipeline's stages (s).
#[derive(Debug, Clone, Serialize)]
pub struct Times {
    /// Generating the demonstrations.
    pub demos: f64,
    /// Learning, fit solves and the learning files.
    pub learning: f64,
    /// The generalisation solve.
    pub generalize: f64,
    /// generalize.png and motion.gif.
    pub plots: f64,
    /// Everything.
    pub total: f64,
}

/// report.json.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Scenario name.
    pub scenario: String,
    /// Where it came from.
    pub origin: String,
    /// Total loss at the initial guess.
    pub loss_initial: f64,
    /// Total loss at the learned parameters.
    pub loss_final: f64,
    /// `loss_initial / loss_final`.
    pub loss_drop: f64,
    /// Largest relative parameter error.
    pub max_relative_error: f64,
    /// The learning record (parameters, settings, statuses, timing), as in learn.json.
    pub learning: LearnRecord,
    /// The reproduced motion from the first demonstration's start.
    pub reproduced: MotionReport,
    /// The generalisation run, if the scenario has one.
    pub generalize: Option<GeneralizeReport>,
    /// Stage times.
    pub times: Times,
    /// Every solve converged.
    pub converged: bool,
    /// Files written.
    pub files: Vec<String>,
}

/// Runs `d3g run`; returns whether every solve converged.
pub fn run(args: &RunArgs) -> Result<bool> {
    if args.scenario == "all" {
        return run_all(args);
    }
    let loaded = load(&args.scenario)?;
    let out = out_dir(&args.out, &loaded);
    let (report, log) = run_one(&loaded, args, &out, true)?;
    print!("{log}");
    Ok(report.converged)
}

/// One experiment; returns the report and the text to print.
fn run_one(
    loaded: &Loaded,
    args: &RunArgs,
    out: &Path,
    progress: bool,
) -> Result<(Report, String)> {
    let t_total = Instant::now();
    let sc = &loaded.scenario;
    let origin = loaded.origin.as_str();
    let spec = args.generate.spec(sc);
    let t = Instant::now();
    let demos = generate_demos(loaded, &spec)?;
    let demo_seconds = t.elapsed().as_secs_f64();
    ensure_dir(out)?;
    let demo_file = out.join("demos.csv");
    demo_io::write(&demo_file, &sc.name, &sc.game, &demos)?;
    let source = DemoSource {
        file: Some(demo_file.display().to_string()),
        generated: Some(GeneratedRecord {
            count: spec.count,
            noise: spec.noise,
            seed: spec.seed,
            perturbation: spec.perturbation,
        }),
    };
    let t = Instant::now();
    let fit = FitFigure {
        png: "learn.png",
        svg: "learn.svg",
        footprints: true,
        progress,
    };
    let learned = learn_and_write(loaded, demos, source, &args.learn, out, &["demos.csv"], fit)?;
    let learn_seconds = t.elapsed().as_secs_f64();
    let mut log = learned.log.clone();
    let mut converged = learned.ok;
    let mut files = learned.record.files.clone();

    let reproduced = learned
        .fits
        .first()
        .map(|(trajs, st)| MotionReport::new(&sc.game, trajs, *st))
        .ok_or_else(|| anyhow!("{origin}: no reproduced motion"))?;
    logln!(log, "  reproduced motion: {}", reproduced.line());

    let (mut gen_seconds, mut plot_seconds) = (0.0, 0.0);
    let generalize = match &sc.generalize {
        None => None,
        Some(g) => {
            let thetas = d3g::scenario::transfer(&sc.game, &learned.params, &g.game)
                .map_err(|e| anyhow!("{origin}: [generalize]: {e}"))?;
            let mut game = g.game.clone();
            game.set_thetas(&thetas);
            let t = Instant::now();
            let sol = cold_solve(&game, sc.learning.cold_solver, sc.learning.sweep)
                .map_err(|e| anyhow!("{origin}: [generalize]: {e}"))?;
            gen_seconds = t.elapsed().as_secs_f64();
            let trajs = trajectories(&game, &sol);
            let motion = MotionReport::new(&game, &trajs, sol.status);
            if !sol.status.is_converged() {
                converged = false;
                logln!(
                    log,
                    "warning: {origin}: the generalisation solve did not converge ({}); files written anyway",
                    sol.status
                );
            }
            let t = Instant::now();
            let title = format!(
                "{}: generalisation with the learned game ({} robots)",
                sc.name,
                game.robots.len()
            );
            let mut scene = solution_scene(&game, &trajs, title);
            scene.tracks.extend(payload_track(&game, &trajs));
            for n in ["generalize.png", "generalize.svg"] {
                plot_trajectories(&out.join(n), &scene).with_context(|| format!("plotting {n}"))?;
            }
            let frames = motion_frames(&game, &trajs, &sc.name);
            let delay = (1000.0 * game.dt * game.horizon as f64 / frames.len() as f64)
                .clamp(40.0, 500.0) as u32;
            animate(&out.join("motion.gif"), &frames, delay).context("writing motion.gif")?;
            plot_seconds = t.elapsed().as_secs_f64();
            files.extend(["generalize.png", "generalize.svg", "motion.gif"].map(String::from));
            logln!(
                log,
                "  generalisation ({} robots, {}): {} in {:.2} s; {}",
                game.robots.len(),
                sol.solver.name(),
                sol.status,
                gen_seconds,
                motion.line()
            );
            Some(GeneralizeReport {
                description: g.description.clone(),
                robots: game.robots.len(),
                horizon: game.horizon,
                mapping:
                    "each robot takes the mean learned value over the training robots of its model"
                        .into(),
                params: game
                    .robots
                    .iter()
                    .map(|r| r.params.iter().map(|p| (p.name.clone(), p.value)).collect())
                    .collect(),
                solver: sol.solver.name().to_string(),
                iterations: sol.iterations,
                residual: sol.residual,
                seconds: gen_seconds,
                motion,
            })
        }
    };
    files.push("report.json".into());
    let rec = &learned.record;
    let report = Report {
        scenario: sc.name.clone(),
        origin: origin.to_string(),
        loss_initial: rec.loss.initial,
        loss_final: rec.loss.last,
        loss_drop: rec.loss.drop,
        max_relative_error: rec.max_relative_error,
        learning: rec.clone(),
        reproduced,
        generalize,
        times: Times {
            demos: demo_seconds,
            learning: learn_seconds,
            generalize: gen_seconds,
            plots: plot_seconds,
            total: t_total.elapsed().as_secs_f64(),
        },
        converged,
        files: files.clone(),
    };
    write_json(&out.join("report.json"), &report)?;
    logln!(
        log,
        "  total {:.2} s (demos {:.2} s, learning {:.2} s, generalisation {:.2} s, plots {:.2} s); also wrote: generalize.png, motion.gif, report.json",
        report.times.total,
        demo_seconds,
        learn_seconds,
        gen_seconds,
        plot_seconds
    );
    Ok((report, log))
}

/// A cold-start solve; if the solver does not converge and is not newton, newton polishes
/// from where it stopped.
fn cold_solve(game: &Game, solver: SolverKind, sweep: Sweep) -> Result<forward::Solution> {
    let settings = ForwardSettings {
        sweep,
        ..ForwardSettings::for_solver(solver)
    };
    let sol = forward::solve(game, &settings, None).map_err(|e| anyhow!("{e}"))?;
    if sol.status.is_converged() || solver == SolverKind::Newton {
        return Ok(sol);
    }
    let polish = forward::solve(
        game,
        &ForwardSettings::for_solver(SolverKind::Newton),
        Some(&sol.z),
    )
    .map_err(|e| anyhow!("{e}"))?;
    Ok(
        if polish.status.is_converged() || polish.residual < sol.residual {
            polish
        } else {
            sol
        },
    )
}

/// The payload's path (the centroid of the carriers: robots with a `payload_height` term),
/// drawn dashed black; `None` without a payload.
fn payload_track(game: &Game, trajs: &[Trajectory]) -> Option<Track> {
    let carriers: Vec<usize> = (0..game.robots.len())
        .filter(|&i| {
            game.robots[i]
                .terms
                .iter()
                .any(|t| t.term.name() == "payload_height")
        })
        .collect();
    if carriers.is_empty() {
        return None;
    }
    let k = carriers.len() as f64;
    let points = (0..=game.horizon)
        .map(|t| {
            carriers.iter().fold([0.0, 0.0], |c, &i| {
                let p = game.robots[i].model.kin_f64(&trajs[i].states[t]).pos;
                [c[0] + p[0] / k, c[1] + p[1] / k]
            })
        })
        .collect();
    Some(Track {
        label: Some("payload (centroid)".into()),
        color: RGBColor(30, 30, 30),
        line: LineKind::Dashed,
        points,
        start_marker: false,
        goal: None,
        footprint: None,
        poses: Vec::new(),
    })
}

/// Animation frames: the whole paths faint, the travelled part solid, footprints now.
fn motion_frames(game: &Game, trajs: &[Trajectory], name: &str) -> Vec<Scene> {
    let full = solution_scene(game, trajs, String::new());
    let bounds = fitted_bounds(&full);
    let payload = payload_track(game, trajs);
    let tt = game.horizon;
    let count = GIF_FRAMES.min(tt + 1).max(2);
    (0..count)
        .map(|k| {
            let t = (k * tt + (count - 1) / 2) / (count - 1);
            let mut scene = full.clone();
            scene.title = format!("{name}: t = {:.1} s", t as f64 * game.dt);
            scene.bounds = bounds;
            scene.footprint_note = None;
            let mut tracks = Vec::with_capacity(2 * scene.tracks.len());
            for tr in &scene.tracks {
                let mut faint = tr.clone();
                faint.line = LineKind::Faint;
                faint.label = None;
                faint.poses.clear();
                faint.start_marker = false;
                tracks.push(faint);
            }
            for (r, (tr, traj)) in game.robots.iter().zip(scene.tracks.iter().zip(trajs)) {
                let mut now = tr.clone();
                now.points.truncate(t + 1);
                now.poses = vec![Pose {
                    pos: now.points[t.min(now.points.len() - 1)],
                    heading: r.model.heading(&traj.states[t.min(traj.states.len() - 1)]),
                }];
                tracks.push(now);
            }
            if let Some(p) = &payload {
                let mut p = p.clone();
                p.points.truncate(t + 1);
                tracks.push(p);
            }
            scene.tracks = tracks;
            scene
        })
        .collect()
}

/// `d3g run all`: the built-in experiments, two at a time (the machine has 2 cores), each
/// into out/<name>/ (or DIR/<name>/ with --out DIR); then DIR/summary.md.
fn run_all(args: &RunArgs) -> Result<bool> {
    let root = args.out.clone().unwrap_or_else(|| PathBuf::from("out"));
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
                let out = root.join(name);
                let res = load(name).and_then(|loaded| run_one(&loaded, args, &out, false));
                let res = match res {
                    Ok((report, log)) => {
                        print!("{log}");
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
    ensure_dir(&root)?;
    let path = root.join("summary.md");
    write_atomic(&path, summary.as_bytes())?;
    println!(
        "all {} experiments in {seconds:.1} s (wall clock, {workers} at a time); wrote {}",
        EXPERIMENTS.len(),
        path.display()
    );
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
        .all(|(_, r)| r.as_ref().is_ok_and(|r| r.converged)))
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn motion_frames_share_fixed_bounds_and_end_at_the_horizon() {
        let sc = d3g::scenario::builtin("formation-gap").unwrap().unwrap();
        let sol = forward::solve(
            &sc.game,
            &ForwardSettings::for_solver(SolverKind::BestResponse),
            None,
        )
        .unwrap();
        let trajs = trajectories(&sc.game, &sol);
        let frames = motion_frames(&sc.game, &trajs, "formation-gap");
        assert_eq!(frames.len(), GIF_FRAMES.min(sc.game.horizon + 1));
        let b = frames[0].bounds.expect("fixed bounds");
        assert!(frames.iter().all(|f| f.bounds == Some(b)));
        // The last frame's travelled tracks reach x^T; the first frame's are one point.
        let m = sc.game.robots.len();
        let last = &frames[frames.len() - 1].tracks[m..];
        assert!(last.iter().all(|t| t.points.len() == sc.game.horizon + 1));
        assert!(frames[0].tracks[m..].iter().all(|t| t.points.len() == 1));
        let dir = std::env::temp_dir().join(format!("d3g-frames-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        plot_trajectories(&dir.join("frame.png"), &frames[frames.len() / 2]).unwrap();
        animate(&dir.join("motion.gif"), &frames[..3], 100).unwrap();
        let gif = std::fs::read(dir.join("motion.gif")).unwrap();
        assert_eq!(&gif[..6], b"GIF89a");
    }
}
