//! `d3g demo`, `d3g learn` and `d3g run`: demonstrations, learning (paper Algorithm 1) and
//! both in one command, with their output files.

use crate::demo_io;
use crate::io::{cell, ensure_dir, write_atomic, write_csv, write_json};
use crate::learned;
use crate::load::{load, Loaded};
use crate::output::{solution_scene, trajectories, Trajectory};
use crate::plot::{color, plot_loss, plot_trajectories, LineKind, Track};
use crate::solve::{at_least_one, positive_finite, SolverArg};
use anyhow::{anyhow, Context, Result};
use clap::{Args, ValueEnum};
use d3g::backward::{BackwardKind, BackwardSettings};
use d3g::demo::{generate, Demo, DemoSpec};
use d3g::forward::{self, ForwardSettings, Status};
use d3g::learn::{
    GradientMode, IterationRecord, LearnResult, LearnSettings, Learner, OptimizerKind, StopReason,
};
use d3g::Game;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use plotters::style::RGBColor;
use serde::Serialize;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// `writeln!` into a `String` (which cannot fail): summaries are built as text so that
/// `d3g run all` can print each scenario's block whole while others are still running.
macro_rules! logln {
    ($dst:expr, $($arg:tt)*) => {{
        use std::fmt::Write as _;
        let _ = writeln!($dst, $($arg)*);
    }};
}
pub(crate) use logln;

/// Which fit figure `learn_and_write` draws and whether it shows progress.
#[derive(Debug, Clone, Copy)]
pub(crate) struct FitFigure {
    /// PNG file name.
    pub png: &'static str,
    /// SVG file name.
    pub svg: &'static str,
    /// Draw footprints at a few time steps on the fitted motion.
    pub footprints: bool,
    /// Progress bar / log lines on stderr.
    pub progress: bool,
}

impl FitFigure {
    /// `d3g learn`: fit.png without footprints, with progress.
    pub const LEARN: FitFigure = FitFigure {
        png: "fit.png",
        svg: "fit.svg",
        footprints: false,
        progress: true,
    };
}

/// What learning produced, for callers that go on (generalisation, reports).
pub(crate) struct LearnOutcome {
    /// Every solve converged.
    pub ok: bool,
    /// Learned θ per robot.
    pub params: Vec<Vec<f64>>,
    /// The learn.json record.
    pub record: LearnRecord,
    /// The printed summary.
    pub log: String,
    /// Equilibria at the learned parameters from the first demonstrations' starts.
    pub fits: Vec<(Vec<Trajectory>, Status)>,
}

/// Gradient modes on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum GradArg {
    /// The paper's: robot i's own loss through the network's response to θ_i.
    Local,
    /// The exact gradient of the total loss (adjoint, one right-hand side).
    Full,
}

/// Update rules on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum OptimizerArg {
    /// Projected gradient descent (the paper's).
    Gd,
    /// Projected Adam.
    Adam,
    /// Per-robot Levenberg–Marquardt on its own loss (needs `--grad local`).
    GaussNewton,
}

/// Backward (diff-KKT) solvers on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum BackwardArg {
    /// Paper Algorithm 2 with local block preconditioning (distributed).
    NetworkFlow,
    /// Paper Algorithm 2 as printed (distributed; slow on real systems).
    NetworkFlowPlain,
    /// Block Jacobi: each robot solves its own block (distributed).
    BlockJacobi,
    /// One sparse LU of the whole system (centralised).
    Direct,
}

impl From<GradArg> for GradientMode {
    fn from(g: GradArg) -> Self {
        match g {
            GradArg::Local => GradientMode::Local,
            GradArg::Full => GradientMode::Full,
        }
    }
}

impl From<OptimizerArg> for OptimizerKind {
    fn from(o: OptimizerArg) -> Self {
        match o {
            OptimizerArg::Gd => OptimizerKind::Gd,
            OptimizerArg::Adam => OptimizerKind::Adam,
            OptimizerArg::GaussNewton => OptimizerKind::GaussNewton,
        }
    }
}

impl From<BackwardArg> for BackwardKind {
    fn from(b: BackwardArg) -> Self {
        match b {
            BackwardArg::NetworkFlow => BackwardKind::NetworkFlow,
            BackwardArg::NetworkFlowPlain => BackwardKind::NetworkFlowPlain,
            BackwardArg::BlockJacobi => BackwardKind::BlockJacobi,
            BackwardArg::Direct => BackwardKind::Direct,
        }
    }
}

fn nonnegative(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        Ok(_) => Err("must be a finite number ≥ 0".into()),
        Err(e) => Err(e.to_string()),
    }
}

/// How demonstrations are generated (defaults from the scenario's `[learning]` table).
#[derive(Debug, Clone, Args)]
pub struct GenerateOpts {
    /// Number of demonstrations [default: the scenario's learning.demos].
    #[arg(long, value_name = "D", value_parser = at_least_one)]
    pub count: Option<usize>,
    /// Standard deviation of the Gaussian noise added to states (t ≥ 1) and controls
    /// [default: learning.noise].
    #[arg(long, value_name = "SIGMA", value_parser = nonnegative)]
    pub noise: Option<f64>,
    /// Random seed [default: learning.seed].
    #[arg(long, value_name = "S")]
    pub seed: Option<u64>,
    /// Standard deviation of the initial positions' perturbation between demonstrations
    /// (the first starts at the scenario's x0) [default: learning.perturbation].
    #[arg(long, value_name = "P", value_parser = nonnegative)]
    pub perturbation: Option<f64>,
}

impl GenerateOpts {
    pub(crate) fn spec(&self, sc: &d3g::scenario::Scenario) -> DemoSpec {
        let l = &sc.learning;
        DemoSpec {
            count: self.count.unwrap_or(l.demos),
            noise: self.noise.unwrap_or(l.noise),
            seed: self.seed.unwrap_or(l.seed),
            perturbation: self.perturbation.unwrap_or(l.perturbation),
        }
    }
}

/// Learning options (defaults from the scenario's `[learning]` table where it has them).
#[derive(Debug, Clone, Args)]
pub struct LearnOpts {
    /// Gradient each robot descends [default: the scenario's learning.grad, else full].
    #[arg(long, value_enum)]
    pub grad: Option<GradArg>,
    /// Update rule [default: learning.optimizer, else adam].
    #[arg(long, value_enum)]
    pub optimizer: Option<OptimizerArg>,
    /// Learning rate η [default: the scenario's learning.lr].
    #[arg(long, value_name = "ETA", value_parser = positive_finite)]
    pub lr: Option<f64>,
    /// Learning iterations [default: learning.iters].
    #[arg(long, value_name = "K")]
    pub iters: Option<usize>,
    /// Backward (diff-KKT) linear solver.
    #[arg(long, value_enum, default_value_t = BackwardArg::Direct)]
    pub backward: BackwardArg,
    /// Forward Nash solver [default: learning.solver, else newton].
    #[arg(long, value_enum)]
    pub solver: Option<SolverArg>,
    /// Stop when the total loss is at most this.
    #[arg(long, value_name = "X", value_parser = nonnegative, default_value_t = 0.0)]
    pub loss_tol: f64,
    /// Stop when no parameter moves by more than this (relative to max(1, |θ|)).
    #[arg(long, value_name = "X", value_parser = nonnegative, default_value_t = 0.0)]
    pub param_tol: f64,
}

impl LearnOpts {
    fn settings(&self, sc: &d3g::scenario::Scenario) -> LearnSettings {
        LearnSettings {
            forward: ForwardSettings {
                sweep: sc.learning.sweep,
                ..ForwardSettings::for_solver(self.solver.map_or(sc.learning.solver, Into::into))
            },
            backward: BackwardSettings::for_solver(self.backward.into()),
            mode: self.grad.map_or(sc.learning.grad, Into::into),
            optimizer: self.optimizer.map_or(sc.learning.optimizer, Into::into),
            lr: self.lr.unwrap_or(sc.learning.lr),
            max_iters: self.iters.unwrap_or(sc.learning.iters),
            loss_tol: self.loss_tol,
            param_tol: self.param_tol,
            ..Default::default()
        }
    }
}

/// Options of `d3g demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Built-in scenario name (see `d3g scenarios`) or path to a scenario TOML file.
    #[arg(default_value = "lq-formation")]
    pub scenario: String,
    #[command(flatten)]
    pub generate: GenerateOpts,
    /// Output file; the format follows the extension: .csv, .json, .npy or .npz
    /// [default: out/<scenario name>/demos.csv].
    #[arg(
        short = 'o',
        long = "output",
        visible_alias = "out",
        value_name = "FILE"
    )]
    pub output: Option<PathBuf>,
}

/// Options of `d3g learn`.
#[derive(Debug, Args)]
pub struct LearnArgs {
    /// Built-in scenario name or path to a scenario TOML file (learning starts from its
    /// `init` values).
    #[arg(default_value = "lq-formation")]
    pub scenario: String,
    /// Demonstration file (.csv, .json, .npy or .npz), e.g. from `d3g demo`.
    #[arg(long, value_name = "FILE")]
    pub demos: PathBuf,
    #[command(flatten)]
    pub learn: LearnOpts,
    /// Output directory [default: out/<scenario name>].
    #[arg(short = 'o', long = "out", value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// Options of `d3g run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Built-in scenario name, path to a scenario TOML file, or `all` (the five experiments,
    /// two at a time, and out/summary.md).
    #[arg(default_value = "lq-formation")]
    pub scenario: String,
    #[command(flatten)]
    pub generate: GenerateOpts,
    #[command(flatten)]
    pub learn: LearnOpts,
    /// Output directory [default: out/<scenario name>].
    #[arg(short = 'o', long = "out", value_name = "DIR")]
    pub out: Option<PathBuf>,
}

pub(crate) fn generate_demos(loaded: &Loaded, spec: &DemoSpec) -> Result<Vec<Demo>> {
    let sc = &loaded.scenario;
    generate(
        &sc.game,
        spec,
        &ForwardSettings {
            sweep: sc.learning.sweep,
            ..ForwardSettings::for_solver(sc.learning.cold_solver)
        },
    )
    .map_err(|e| anyhow!("{}: generating demonstrations: {e}", loaded.origin))
}

fn spec_text(spec: &DemoSpec) -> String {
    format!(
        "noise {}, seed {}, perturbation {}",
        spec.noise, spec.seed, spec.perturbation
    )
}

/// Runs `d3g demo`.
pub fn run_demo(args: &DemoArgs) -> Result<()> {
    let loaded = load(&args.scenario)?;
    let sc = &loaded.scenario;
    let spec = args.generate.spec(sc);
    let path = args
        .output
        .clone()
        .unwrap_or_else(|| PathBuf::from("out").join(&sc.name).join("demos.csv"));
    demo_io::Format::of(&path)?;
    let demos = generate_demos(&loaded, &spec)?;
    demo_io::write(&path, &sc.name, &sc.game, &demos)?;
    println!(
        "{} ({}): {} demonstration(s), {}; T = {}, {} robots",
        sc.name,
        loaded.origin,
        demos.len(),
        spec_text(&spec),
        sc.game.horizon,
        sc.game.robots.len()
    );
    println!("  wrote: {}", path.display());
    Ok(())
}

/// Runs `d3g learn`; returns whether every solve converged.
pub fn run_learn(args: &LearnArgs) -> Result<bool> {
    let loaded = load(&args.scenario)?;
    let demos = demo_io::read(&args.demos, &loaded.scenario.game)?;
    let out = out_dir(&args.out, &loaded);
    let source = DemoSource {
        file: Some(args.demos.display().to_string()),
        generated: None,
    };
    let outcome = learn_and_write(
        &loaded,
        demos,
        source,
        &args.learn,
        &out,
        &[],
        FitFigure::LEARN,
    )?;
    print!("{}", outcome.log);
    Ok(outcome.ok)
}

pub(crate) fn out_dir(out: &Option<PathBuf>, loaded: &Loaded) -> PathBuf {
    out.clone()
        .unwrap_or_else(|| PathBuf::from("out").join(&loaded.scenario.name))
}

/// Where the demonstrations came from.
#[derive(Debug, Clone, Serialize)]
pub(crate) struct DemoSource {
    pub(crate) file: Option<String>,
    pub(crate) generated: Option<GeneratedRecord>,
}

#[derive(Debug, Clone, Serialize)]
pub(crate) struct GeneratedRecord {
    pub(crate) count: usize,
    pub(crate) noise: f64,
    pub(crate) seed: u64,
    pub(crate) perturbation: f64,
}

/// Progress of the learning loop: a bar on a terminal, log lines otherwise.
struct Progress {
    show: bool,
    bar: Option<ProgressBar>,
    start: Instant,
    iters: usize,
}

impl Progress {
    fn new(iters: usize, show: bool) -> Self {
        let bar = (show && std::io::stderr().is_terminal()).then(|| {
            let style = ProgressStyle::with_template(
                "{prefix} [{bar:30.cyan/blue}] {pos:>5}/{len} {msg}  {per_sec}  eta {eta}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> ");
            let bar =
                ProgressBar::with_draw_target(Some(iters as u64 + 1), ProgressDrawTarget::stderr());
            bar.set_style(style);
            bar.set_prefix("learning");
            bar
        });
        Progress {
            show,
            bar,
            start: Instant::now(),
            iters,
        }
    }

    fn observe(&self, rec: &IterationRecord) {
        match &self.bar {
            Some(bar) => {
                bar.set_position(rec.iter as u64 + 1);
                bar.set_message(format!("loss {:.3e}", rec.total));
            }
            None => {
                if self.show && (rec.iter.is_multiple_of(10) || rec.iter == self.iters) {
                    let rate = rec.iter as f64 / self.start.elapsed().as_secs_f64().max(1e-9);
                    eprintln!(
                        "learning: iteration {:>5}/{}  loss {:.4e}  {:.1} it/s",
                        rec.iter, self.iters, rec.total, rate
                    );
                }
            }
        }
    }

    fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}

/// Snake-case name of a status, as in the JSON files.
pub(crate) fn status_name(s: Status) -> String {
    serde_json::to_value(s)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_else(|| s.to_string())
}

fn stop_name(s: StopReason) -> String {
    serde_json::to_value(s)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default()
}

/// One learnable parameter: where it is and its values.
#[derive(Debug, Clone, Serialize)]
pub(crate) struct ParamRecord {
    pub(crate) robot: usize,
    pub(crate) name: String,
    #[serde(rename = "true")]
    pub(crate) truth: f64,
    pub(crate) init: f64,
    pub(crate) learned: f64,
    pub(crate) relative_error: f64,
    pub(crate) lower: f64,
    pub(crate) upper: f64,
}

fn relative_error(learned: f64, truth: f64) -> f64 {
    let e = (learned - truth).abs();
    if truth != 0.0 {
        e / truth.abs()
    } else {
        e
    }
}

fn param_records(game: &Game, init: &[Vec<f64>], learned: &[Vec<f64>]) -> Vec<ParamRecord> {
    let mut out = Vec::new();
    for (i, r) in game.robots.iter().enumerate() {
        for (k, p) in r.params.iter().enumerate() {
            if p.learnable {
                out.push(ParamRecord {
                    robot: i,
                    name: p.name.clone(),
                    truth: p.value,
                    init: init[i][k],
                    learned: learned[i][k],
                    relative_error: relative_error(learned[i][k], p.value),
                    lower: p.lower,
                    upper: p.upper,
                });
            }
        }
    }
    out
}

#[derive(Debug, Clone, Serialize)]
pub(crate) struct SettingsRecord {
    pub(crate) grad: String,
    pub(crate) optimizer: String,
    pub(crate) lr: f64,
    pub(crate) iters: usize,
    pub(crate) backward: String,
    pub(crate) solver: String,
    pub(crate) loss_tol: f64,
    pub(crate) param_tol: f64,
}

#[derive(Debug, Clone, Serialize)]
pub(crate) struct LossRecord {
    pub(crate) initial: f64,
    #[serde(rename = "final")]
    pub(crate) last: f64,
    /// initial / final.
    pub(crate) drop: f64,
    pub(crate) initial_per_robot: Vec<f64>,
    pub(crate) final_per_robot: Vec<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub(crate) struct TimingRecord {
    pub(crate) seconds: f64,
    pub(crate) forward_seconds: f64,
    pub(crate) backward_seconds: f64,
    pub(crate) per_iteration_ms: f64,
    pub(crate) fit_seconds: f64,
}

#[derive(Debug, Clone, Serialize)]
pub(crate) struct StatusRecord {
    pub(crate) forward: String,
    pub(crate) backward: String,
    pub(crate) forward_not_converged_iterations: usize,
    pub(crate) backward_not_converged_iterations: usize,
    pub(crate) fit: Vec<String>,
}

#[derive(Debug, Clone, Serialize)]
pub(crate) struct LearnRecord {
    pub(crate) scenario: String,
    pub(crate) origin: String,
    pub(crate) demos: DemoSource,
    pub(crate) demo_count: usize,
    pub(crate) settings: SettingsRecord,
    pub(crate) stop: String,
    pub(crate) iterations: usize,
    pub(crate) loss: LossRecord,
    pub(crate) max_relative_error: f64,
    pub(crate) parameters: Vec<ParamRecord>,
    pub(crate) timing: TimingRecord,
    pub(crate) messages: u64,
    pub(crate) bytes: u64,
    pub(crate) status: StatusRecord,
    pub(crate) files: Vec<String>,
}

/// The history table: one row per record.
fn history_table(game: &Game, history: &[IterationRecord]) -> (Vec<String>, Vec<Vec<String>>) {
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
            row.extend([
                cell(h.forward_seconds),
                cell(h.backward_seconds),
                h.messages.to_string(),
                h.bytes.to_string(),
                status_name(h.forward_status),
                status_name(h.backward_status),
            ]);
            row
        })
        .collect();
    (header, rows)
}

/// At most this many demonstrations are drawn in `fit.png`.
const FIT_DEMOS: usize = 4;

/// Unknowns `z_i = (x^1..x^T, u^0..u^{T-1}, λ = 0)` from a demonstration: a warm start near
/// the equilibrium when the parameters fit.
fn warm_from(demo: &Demo, layout: &d3g::game::Layout) -> Vec<Vec<f64>> {
    (0..demo.states.len())
        .map(|i| {
            let mut z = demo.xi(layout, i);
            z.resize(layout.size(i), 0.0);
            z
        })
        .collect()
}

/// Forward solves of the first `count` demonstrations' games at parameters `thetas`, each
/// warm-started from its demonstration, and cold-started if that does not converge.
fn fit_solutions(
    game: &Game,
    demos: &[Demo],
    thetas: &[Vec<f64>],
    count: usize,
    settings: &ForwardSettings,
) -> Result<Vec<(Vec<Trajectory>, Status)>> {
    let mut g = game.clone();
    g.set_thetas(thetas);
    let layout = g.layout();
    demos
        .iter()
        .take(count)
        .map(|d| {
            let gd = d.game_for(&g);
            let warm = warm_from(d, &layout);
            let mut sol = forward::solve(&gd, settings, Some(&warm))
                .map_err(|e| anyhow!("forward solve at the learned parameters: {e}"))?;
            if !sol.status.is_converged() {
                if let Ok(cold) = forward::solve(&gd, settings, None) {
                    if cold.status.is_converged() || cold.residual < sol.residual {
                        sol = cold;
                    }
                }
            }
            Ok((trajectories(&gd, &sol), sol.status))
        })
        .collect()
}

/// A darker shade of a colour (demonstrations drawn on top of the same robot's fit).
fn darker(c: RGBColor) -> RGBColor {
    let f = |v: u8| (f64::from(v) * 0.55).round() as u8;
    RGBColor(f(c.0), f(c.1), f(c.2))
}

/// A legend-only entry: a track without points.
fn legend_entry(label: &str, color: RGBColor, line: LineKind) -> Track {
    Track {
        label: Some(label.to_string()),
        color,
        line,
        points: Vec::new(),
        start_marker: false,
        goal: None,
        footprint: None,
        poses: Vec::new(),
    }
}

/// The fit figure, per robot in its colour: the equilibrium at the learned parameters from
/// each drawn demonstration's initial state (solid; footprints and goals from the first),
/// the demonstrations on top (dashed, darker shade), and the equilibrium at the initial
/// guess from the first demonstration's start (faint).
fn fit_scene(
    name: &str,
    game: &Game,
    demos: &[Demo],
    fits: &[(Vec<Trajectory>, Status)],
    initial: &[Trajectory],
    footprints: bool,
) -> crate::plot::Scene {
    let shown = fits.len();
    let what = if demos.len() > shown {
        format!("{shown} of {} demonstrations", demos.len())
    } else if shown == 1 {
        "1 demonstration".to_string()
    } else {
        format!("{shown} demonstrations")
    };
    let title = format!("{name}: fit at the learned parameters vs {what}");
    let mut scene = solution_scene(game, &fits[0].0, title);
    // Without footprints by default: near the goals they would hide the lines compared.
    if !footprints {
        for t in &mut scene.tracks {
            t.poses.clear();
        }
        scene.footprint_note = None;
    }
    let track = |r: &d3g::Robot, states: &[Vec<f64>], color: RGBColor, line: LineKind| {
        let mut t = Track::from_states(r.model.as_ref(), states, None, color, line, &[]);
        t.start_marker = false;
        t
    };
    let mut tracks: Vec<Track> = game
        .robots
        .iter()
        .zip(initial)
        .enumerate()
        .map(|(i, (r, tr))| track(r, &tr.states, color(i), LineKind::Faint))
        .collect();
    for (trajs, _) in fits.iter().skip(1) {
        for (i, (r, tr)) in game.robots.iter().zip(trajs).enumerate() {
            let mut t = track(r, &tr.states, color(i), LineKind::Solid);
            t.start_marker = true;
            tracks.push(t);
        }
    }
    tracks.append(&mut scene.tracks);
    for demo in demos.iter().take(shown) {
        for (i, r) in game.robots.iter().enumerate() {
            tracks.push(track(
                r,
                &demo.states[i],
                darker(color(i)),
                LineKind::Dashed,
            ));
        }
    }
    let grey = RGBColor(90, 90, 90);
    tracks.push(legend_entry("demonstration", grey, LineKind::Dashed));
    if !initial.is_empty() {
        tracks.push(legend_entry("initial guess", grey, LineKind::Faint));
    }
    scene.tracks = tracks;
    scene
}

fn fmt_value(v: f64) -> String {
    if v == 0.0 || (1e-3..1e6).contains(&v.abs()) {
        format!("{v:.6}")
    } else {
        format!("{v:.5e}")
    }
}

fn param_table(params: &[ParamRecord], out: &mut String) {
    let w = params
        .iter()
        .map(|p| p.name.len())
        .max()
        .unwrap_or(9)
        .max(9);
    logln!(
        out,
        "  {:>5}  {:<w$}  {:>13}  {:>13}  {:>13}  {:>10}",
        "robot",
        "parameter",
        "true",
        "init",
        "learned",
        "rel. error"
    );
    for p in params {
        logln!(
            out,
            "  {:>5}  {:<w$}  {:>13}  {:>13}  {:>13}  {:>10.2e}",
            p.robot,
            p.name,
            fmt_value(p.truth),
            fmt_value(p.init),
            fmt_value(p.learned),
            p.relative_error
        );
    }
}

/// The original scenario text of a loaded scenario.
fn scenario_text(loaded: &Loaded) -> Result<String> {
    match loaded.origin.strip_prefix("builtin:") {
        Some(name) => d3g::scenario::builtins()
            .into_iter()
            .find(|(n, _)| *n == name)
            .map(|(_, t)| t.to_string())
            .ok_or_else(|| anyhow!("no built-in scenario `{name}`")),
        None => std::fs::read_to_string(&loaded.origin)
            .with_context(|| format!("cannot read scenario file `{}`", loaded.origin)),
    }
}

fn learned_toml(
    loaded: &Loaded,
    res: &LearnResult,
    init: &[Vec<f64>],
    what: &str,
) -> Result<String> {
    let sc = &loaded.scenario;
    let mut header = format!(
        "# Learned by d3g from {}.\n\
         #\n\
         # This is the scenario {} with every robot's learned values written in as its\n\
         # own true values: learned dynamics parameters in robots[i].dynamics, learned term\n\
         # fields in the robot's own [[robots.objective]] entry for that term (which replaces\n\
         # the global [[objective]] entry for this robot). Solve it with `d3g solve FILE`.\n#\n",
        what.replacen(" (", "\n# (", 1),
        loaded.origin
    );
    header.push_str("# robot  parameter                     init         learned\n");
    for p in param_records(&sc.game, init, &res.params) {
        header.push_str(&format!(
            "# {:>5}  {:<24}  {:>12}  {:>14}\n",
            p.robot,
            p.name,
            fmt_value(p.init),
            fmt_value(p.learned)
        ));
    }
    header.push('\n');
    let text = scenario_text(loaded)?;
    Ok(
        match learned::rewrite(&text, &sc.name, &sc.game, &res.params, &header) {
            Ok(t) => t,
            Err(why) => {
                eprintln!(
                    "warning: {}: cannot write the learned values into the scenario ({why}); learned.toml lists them as [[learned]] tables",
                    loaded.origin
                );
                learned::plain(&sc.game, &res.params, &header)
            }
        },
    )
}

/// Learns from `demos`, writes every output file into `out`, prints the summary; returns
/// whether every solve converged. `extra_files` are already written files to list.
pub(crate) fn learn_and_write(
    loaded: &Loaded,
    demos: Vec<Demo>,
    source: DemoSource,
    opts: &LearnOpts,
    out: &Path,
    extra_files: &[&str],
    fit: FitFigure,
) -> Result<LearnOutcome> {
    let sc = &loaded.scenario;
    let origin = loaded.origin.as_str();
    let game = &sc.game;
    let settings = opts.settings(sc);
    let demo_count = demos.len();
    let mut learner = Learner::new(game, demos.clone(), settings.clone())
        .map_err(|e| anyhow!("{origin}: {e}"))?;
    // The first forward solves start from the demonstrations themselves (noisy, λ = 0):
    // near the equilibrium when the initial guess is, and never worse than a cold start.
    let layout = game.layout();
    for (d, demo) in demos.iter().enumerate() {
        learner.warm_start(d, warm_from(demo, &layout));
    }
    let progress = Progress::new(settings.max_iters, fit.progress);
    let t0 = Instant::now();
    let res = learner.run(&sc.init, &mut |rec| {
        progress.observe(rec);
        true
    });
    progress.finish();
    let res = res.map_err(|e| anyhow!("{origin}: learning failed: {e}"))?;
    let seconds = t0.elapsed().as_secs_f64();
    let (Some(first), Some(last)) = (res.history.first(), res.history.last()) else {
        anyhow::bail!("{origin}: learning produced no iterations");
    };

    let t1 = Instant::now();
    let fits = fit_solutions(game, &demos, &res.params, FIT_DEMOS, &settings.forward)
        .map_err(|e| anyhow!("{origin}: {e}"))?;
    // The initial guess's equilibrium from the first demonstration's start (none if it
    // does not converge: learning moved away from it anyway).
    let initial = fit_solutions(game, &demos, &sc.init, 1, &settings.forward)
        .ok()
        .and_then(|mut f| f.pop())
        .filter(|(_, s)| s.is_converged())
        .map(|(t, _)| t)
        .unwrap_or_default();
    let fit_seconds = t1.elapsed().as_secs_f64();

    ensure_dir(out)?;
    let names = [
        "learned.toml",
        "history.csv",
        "learn.json",
        "loss.png",
        "loss.svg",
        fit.png,
        fit.svg,
    ];
    let file = |n: &str| out.join(n);
    let what = match (&source.file, &source.generated) {
        (_, Some(g)) => format!(
            "{demo_count} demonstration(s) generated from the true parameters ({})",
            spec_text(&DemoSpec {
                count: g.count,
                noise: g.noise,
                seed: g.seed,
                perturbation: g.perturbation
            })
        ),
        (Some(f), None) => format!("{demo_count} demonstration(s) in {f}"),
        (None, None) => format!("{demo_count} demonstration(s)"),
    };
    write_atomic(
        &file("learned.toml"),
        learned_toml(loaded, &res, &sc.init, &what)?.as_bytes(),
    )?;
    let (header, rows) = history_table(game, &res.history);
    write_csv(&file("history.csv"), &header, &rows)?;

    let m = game.robots.len();
    let mut series = vec![(
        "total".to_string(),
        res.history.iter().map(|h| h.total).collect::<Vec<f64>>(),
    )];
    if m <= 12 {
        series.extend((0..m).map(|i| {
            (
                format!("robot {i}"),
                res.history.iter().map(|h| h.losses[i]).collect(),
            )
        }));
    }
    let loss_title = format!(
        "{}: loss ({}, {}, lr {}, {} backward)",
        sc.name, settings.mode, settings.optimizer, settings.lr, settings.backward.solver
    );
    for n in ["loss.png", "loss.svg"] {
        plot_loss(&file(n), &series, &loss_title).with_context(|| format!("plotting {n}"))?;
    }
    let scene = fit_scene(&sc.name, game, &demos, &fits, &initial, fit.footprints);
    for n in [fit.png, fit.svg] {
        plot_trajectories(&file(n), &scene).with_context(|| format!("plotting {n}"))?;
    }

    let params = param_records(game, &sc.init, &res.params);
    let max_err = params
        .iter()
        .map(|p| p.relative_error)
        .fold(0.0_f64, f64::max);
    let forward_seconds: f64 = res.history.iter().map(|h| h.forward_seconds).sum();
    let backward_seconds: f64 = res.history.iter().map(|h| h.backward_seconds).sum();
    let bad_fwd = res
        .history
        .iter()
        .filter(|h| !h.forward_status.is_converged())
        .count();
    let bad_bwd = res
        .history
        .iter()
        .filter(|h| !h.backward_status.is_converged())
        .count();
    let iterations = res.history.len() - 1;
    let drop = first.total / last.total;
    let mut files: Vec<String> = extra_files.iter().map(|s| s.to_string()).collect();
    files.extend(names.iter().map(|s| s.to_string()));
    let record = LearnRecord {
        scenario: sc.name.clone(),
        origin: origin.to_string(),
        demos: source.clone(),
        demo_count,
        settings: SettingsRecord {
            grad: settings.mode.to_string(),
            optimizer: settings.optimizer.to_string(),
            lr: settings.lr,
            iters: settings.max_iters,
            backward: settings.backward.solver.name().to_string(),
            solver: settings.forward.solver.name().to_string(),
            loss_tol: settings.loss_tol,
            param_tol: settings.param_tol,
        },
        stop: stop_name(res.stop),
        iterations,
        loss: LossRecord {
            initial: first.total,
            last: last.total,
            drop,
            initial_per_robot: first.losses.clone(),
            final_per_robot: last.losses.clone(),
        },
        max_relative_error: max_err,
        parameters: params.clone(),
        timing: TimingRecord {
            seconds,
            forward_seconds,
            backward_seconds,
            per_iteration_ms: 1e3 * seconds / res.history.len() as f64,
            fit_seconds,
        },
        messages: res.history.iter().map(|h| h.messages).sum(),
        bytes: res.history.iter().map(|h| h.bytes).sum(),
        status: StatusRecord {
            forward: status_name(last.forward_status),
            backward: status_name(last.backward_status),
            forward_not_converged_iterations: bad_fwd,
            backward_not_converged_iterations: bad_bwd,
            fit: fits.iter().map(|(_, s)| status_name(*s)).collect(),
        },
        files: files.clone(),
    };
    write_json(&file("learn.json"), &record)?;

    let mut log = String::new();
    logln!(log, "{} ({origin}): learned from {what}", sc.name);
    logln!(
        log,
        "  settings: grad {}, optimizer {}, lr {}, {} iterations, backward {}, forward {}",
        settings.mode,
        settings.optimizer,
        settings.lr,
        settings.max_iters,
        settings.backward.solver,
        settings.forward.solver
    );
    param_table(&params, &mut log);
    logln!(
        log,
        "  loss: {:.4e} -> {:.4e} (drop {:.3e}x) after {iterations} iterations, stopped: {}",
        first.total,
        last.total,
        drop,
        stop_name(res.stop)
    );
    logln!(
        log,
        "  max relative parameter error {max_err:.3e}; {seconds:.2} s ({:.2} ms/iteration: forward {forward_seconds:.2} s, backward {backward_seconds:.2} s)",
        1e3 * seconds / res.history.len() as f64
    );
    logln!(log, "  wrote: {} in {}", files.join(", "), out.display());

    let mut ok = true;
    if res.stop == StopReason::SolverFailure || !last.forward_status.is_converged() {
        logln!(
            log,
            "warning: {origin}: the forward solve did not converge at the last iteration ({}); files written anyway",
            last.forward_status
        );
        ok = false;
    }
    if !last.backward_status.is_converged() {
        logln!(
            log,
            "warning: {origin}: the backward solve ({}) did not converge at the last iteration ({}); files written anyway",
            settings.backward.solver, last.backward_status
        );
        ok = false;
    } else if bad_bwd > 0 {
        logln!(
            log,
            "warning: {origin}: the backward solve ({}) did not converge in {bad_bwd} of {} iterations (inexact gradients there)",
            settings.backward.solver,
            res.history.len()
        );
    }
    if let Some((_, s)) = fits.iter().find(|(_, s)| !s.is_converged()) {
        logln!(
            log,
            "warning: {origin}: a forward solve for {} did not converge ({s})",
            fit.png
        );
        ok = false;
    }
    Ok(LearnOutcome {
        ok,
        params: res.params.clone(),
        record,
        log,
        fits,
    })
}
