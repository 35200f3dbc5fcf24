//! `d3g drive`: the team driven closed loop by its (learned) game in the built-in plant;
//! writes executed.csv, drive.json, drive.png/.svg and drive.gif.

use crate::figures::motion_frames;
use crate::io::{write_csv, write_json};
use crate::load::load;
use crate::outdir::{input, scenario_input, OutputDir, FORCE_HELP};
use crate::plot::{animate, plot_trajectories, LineKind, Track};
use crate::solve::{at_least_one, positive_finite};
use anyhow::{anyhow, Context, Result};
use clap::{Args, ValueEnum};
use d3g::drive::{self, DriveOptions, DriveRun, HorizonRule, Kill, PlantOptions, Replanner, Scene};
use d3g::Game;
use std::path::{Path, PathBuf};

/// The files `d3g drive` writes, as one set.
pub const DRIVE_FILES: [&str; 5] = [
    "executed.csv",
    "drive.json",
    "drive.png",
    "drive.svg",
    "drive.gif",
];

/// Re-plan solvers on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ReplannerArg {
    /// Distributed best-response rounds with the neighbours to the team's equilibrium.
    BestResponse,
    /// One round: each robot re-solves against its neighbours' last plans (cheapest).
    Local,
    /// Centralised newton (the reference).
    Newton,
}

/// Options of `d3g drive`.
#[derive(Debug, Clone, Args)]
pub struct DriveArgs {
    /// Built-in scenario name or path to a scenario TOML file.
    pub scenario: String,
    /// A learned.toml (from `d3g learn`/`d3g run` on this scenario) whose parameters the
    /// robots use [default: the scenario's true parameters].
    #[arg(long, value_name = "FILE")]
    pub learned: Option<PathBuf>,
    /// Drive the scenario's [generalize] scene instead of its own.
    #[arg(long)]
    pub generalize: bool,
    /// Control steps [default: the scenario's T with a shrinking horizon; else until every
    /// goal is reached, at most 2 T].
    #[arg(long, value_name = "N", value_parser = at_least_one)]
    pub steps: Option<usize>,
    /// Re-plan horizon: a number of steps, or `shrinking` (the steps left to T).
    #[arg(long, value_name = "H|shrinking", default_value = "shrinking", value_parser = parse_horizon)]
    pub horizon: HorizonRule,
    /// How the robots re-plan.
    #[arg(long, value_enum, default_value_t = ReplannerArg::BestResponse)]
    pub replanner: ReplannerArg,
    /// best-response re-plans: `jacobi` (everyone responds at once) or `colored` (colour
    /// class by colour class).
    #[arg(long, value_name = "SWEEP", default_value = "colored", value_parser = parse_sweep)]
    pub sweep: d3g::forward::Sweep,
    /// Round limit of a best-response re-plan (newton: iterations).
    #[arg(long, value_name = "N", value_parser = at_least_one, default_value_t = 200)]
    pub max_rounds: usize,
    /// Re-plan every N steps, playing the plan in between.
    #[arg(long, value_name = "N", value_parser = at_least_one, default_value_t = 1)]
    pub replan_every: usize,
    /// Wall-clock budget of one robot's re-plan (ms); a re-plan over it is a miss and the
    /// robot plays its previous plan [default: none; with --realtime: the control period].
    #[arg(long, value_name = "MS", value_parser = positive_finite)]
    pub budget_ms: Option<f64>,
    /// Process noise on every position component per step (standard deviation, m).
    #[arg(long, value_name = "SIGMA", default_value_t = 0.0)]
    pub noise: f64,
    /// Measurement noise on the measured positions (standard deviation, m).
    #[arg(long, value_name = "SIGMA", default_value_t = 0.0)]
    pub measurement_noise: f64,
    /// Model mismatch of the plant: accel_gain, mass and inertia times 1 + FRACTION
    /// (controls scaled for models without them).
    #[arg(long, value_name = "FRACTION", default_value_t = 0.0)]
    pub mismatch: f64,
    /// Control periods between computing a control and the plant applying it.
    #[arg(long, value_name = "STEPS", default_value_t = 0)]
    pub delay: usize,
    /// Plant integration sub-steps per control period (1: the game's own model).
    #[arg(long, value_name = "N", value_parser = at_least_one, default_value_t = 10)]
    pub substeps: usize,
    /// Seed of the plant's noise.
    #[arg(long, value_name = "S", default_value_t = 0)]
    pub seed: u64,
    /// Stop robot I at control step STEP (repeatable): the plant holds it, the others
    /// treat it as an obstacle from then on.
    #[arg(long, value_name = "I@STEP", value_parser = parse_kill)]
    pub kill: Vec<Kill>,
    /// A robot within this distance of its goal has reached it (m).
    #[arg(long, value_name = "M", value_parser = positive_finite, default_value_t = 0.05)]
    pub goal_tolerance: f64,
    /// Robots keep re-planning after reaching their goals (default: an arrived robot stops
    /// there and the others keep clear of it).
    #[arg(long)]
    pub no_park: bool,
    /// Output directory [default: out/<scenario>/drive].
    #[arg(short = 'o', long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    #[arg(long, help = FORCE_HELP)]
    pub force: bool,
}

fn parse_horizon(s: &str) -> Result<HorizonRule, String> {
    s.parse()
}

fn parse_sweep(s: &str) -> Result<d3g::forward::Sweep, String> {
    s.parse()
}

fn parse_kill(s: &str) -> Result<Kill, String> {
    s.parse()
}

impl DriveArgs {
    /// The library's options from the flags.
    pub fn options(&self) -> DriveOptions {
        DriveOptions {
            replanner: match self.replanner {
                ReplannerArg::BestResponse => Replanner::BestResponse,
                ReplannerArg::Local => Replanner::Local,
                ReplannerArg::Newton => Replanner::Newton,
            },
            horizon: self.horizon,
            sweep: self.sweep,
            max_rounds: self.max_rounds,
            steps: self.steps,
            replan_every: self.replan_every,
            budget_ms: self.budget_ms,
            goal_tolerance: self.goal_tolerance,
            plant: PlantOptions {
                substeps: self.substeps,
                noise: self.noise,
                measurement_noise: self.measurement_noise,
                mismatch: self.mismatch,
                delay: self.delay,
                seed: self.seed,
                limits: true,
            },
            kills: self.kill.clone(),
            park: !self.no_park,
            ..DriveOptions::default()
        }
    }
}

/// Runs `d3g drive`; returns whether every live robot reached its goal.
pub fn run(args: &DriveArgs) -> Result<bool> {
    let loaded = load(&args.scenario)?;
    let sc = &loaded.scenario;
    let learned = match &args.learned {
        Some(p) => Some(load(&p.to_string_lossy()).context("--learned")?),
        None => None,
    };
    let scene = if args.generalize {
        Scene::Generalize
    } else {
        Scene::Scenario
    };
    let game = drive::drive_game(
        sc,
        learned.as_ref().map(|l| (&l.scenario, l.origin.as_str())),
        scene,
    )
    .map_err(|e| anyhow!("{e}"))?;
    let options = args.options();
    options
        .validate(&game)
        .map_err(|e| anyhow!("{}: {e}", loaded.origin))?;
    let out = args.out.clone().unwrap_or_else(|| {
        PathBuf::from("out")
            .join(crate::outdir::safe_name(&sc.name))
            .join("drive")
    });
    let mut inputs: Vec<_> = scenario_input(&args.scenario).into_iter().collect();
    if let Some(l) = &args.learned {
        inputs.push(input(l, "learned game"));
    }
    let set = OutputDir::begin_kind(&out, &inputs, "drive", args.force)?;
    eprintln!(
        "driving {} ({} robots, {} re-planning, horizon {}) ...",
        sc.name,
        game.robots.len(),
        options.replanner,
        args.horizon_name()
    );
    let run = drive::drive(&game, &options).map_err(|e| anyhow!("{}: {e}", loaded.origin))?;
    write_files(set.path(), &sc.name, &game, &run)?;
    set.commit()?;
    print_summary(&run, &out);
    Ok(run.metrics.executed.all_goals_reached)
}

impl DriveArgs {
    fn horizon_name(&self) -> String {
        match self.horizon {
            HorizonRule::Shrinking => "shrinking".into(),
            HorizonRule::Fixed(h) => h.to_string(),
        }
    }
}

/// executed.csv, drive.json and the figures into `dir`.
pub fn write_files(dir: &Path, name: &str, game: &Game, run: &DriveRun) -> Result<()> {
    let (header, rows) = d3g_formats::table::executed_table(game, &run.records);
    write_csv(&dir.join(DRIVE_FILES[0]), &header, &rows)?;
    write_json(&dir.join(DRIVE_FILES[1]), &run.metrics)?;
    let scene = drive_scene(game, run, name);
    for n in &DRIVE_FILES[2..4] {
        plot_trajectories(&dir.join(n), &scene).with_context(|| format!("plotting {n}"))?;
    }
    let mut g = game.clone();
    g.horizon = run.metrics.steps;
    let frames = motion_frames(&g, &run.executed, name);
    let delay = (1000.0 * g.dt * g.horizon as f64 / frames.len() as f64).clamp(40.0, 500.0) as u32;
    animate(&dir.join(DRIVE_FILES[4]), &frames, delay).context("writing drive.gif")
}

/// The executed paths solid with footprints, the step-0 plan dashed.
fn drive_scene(game: &Game, run: &DriveRun, name: &str) -> crate::plot::Scene {
    let mut g = game.clone();
    g.horizon = run.metrics.steps;
    let m = &run.metrics;
    let title = format!(
        "{name}: driven closed loop ({}, horizon {}){}",
        m.replanner,
        m.horizon,
        if m.lost.is_empty() {
            String::new()
        } else {
            format!(
                ", lost {:?}",
                m.lost.iter().map(|l| l.robot).collect::<Vec<_>>()
            )
        }
    );
    let mut scene = crate::output::solution_scene(&g, &run.executed, title);
    for (i, (r, plan)) in game.robots.iter().zip(&run.plan).enumerate() {
        let mut t = Track::from_states(
            r.model.as_ref(),
            &plan.states,
            None,
            crate::plot::color(i),
            LineKind::Dashed,
            &[],
        );
        t.start_marker = false;
        scene.tracks.insert(0, t);
    }
    scene.footprint_note = Some(format!(
        "{} (dashed: the step-0 plan)",
        scene.footprint_note.unwrap_or_default()
    ));
    scene
}

fn print_summary(run: &DriveRun, out: &Path) {
    let m = &run.metrics;
    let (worst, open) = m.worst_final_errors();
    println!(
        "  {} steps ({:.1} s): goals {}, worst final error {:.3} m (open loop {:.3} m), {} collisions",
        m.steps,
        m.duration,
        if m.executed.all_goals_reached { "reached" } else { "NOT all reached" },
        worst,
        open,
        m.executed.collisions
    );
    if let Some(c) = m.executed.min_clearance {
        println!("  closest approach beyond the footprints: {c:.3} m");
    }
    println!(
        "  re-plan per robot: p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms; {} misses; {:.0} messages per step",
        m.solve_ms.p50, m.solve_ms.p99, m.solve_ms.max, m.misses, m.messages_per_step
    );
    for l in &m.lost {
        println!(
            "  robot {} lost at step {}: the others went on",
            l.robot, l.step
        );
    }
    println!("  wrote: {} in {}", DRIVE_FILES.join(", "), out.display());
}
