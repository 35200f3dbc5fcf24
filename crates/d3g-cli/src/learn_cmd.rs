//! `d3g demo`, `d3g learn` and `d3g run`: demonstrations, learning (paper Algorithm 1) and
//! both in one command, with their output files.

use crate::demo_io;
use crate::learn_out::{write_learning, FitFigure};
use crate::load::{load, Loaded};
use crate::outdir::{input, interrupted, safe_name, scenario_input, OutputDir};
use crate::solve::{at_least_one, positive_finite, SolverArg, TransportArg};
use crate::Verdict;
use anyhow::{anyhow, Result};
use clap::{Args, ValueEnum};
use d3g::backward::BackwardKind;
use d3g::demo::{Demo, DemoSpec};
use d3g::learn::{GradientMode, IterationRecord, OptimizerKind, StopReason};
use d3g::pipeline::{self, DemoOptions, DemoSource, LearnOptions, Learned};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::path::PathBuf;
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
    #[arg(long, value_name = "SIGMA", value_parser = nonnegative, allow_negative_numbers = true)]
    pub noise: Option<f64>,
    /// Random seed [default: learning.seed].
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub seed: Option<u64>,
    /// Standard deviation of the initial positions' perturbation between demonstrations
    /// (the first starts at the scenario's x0) [default: learning.perturbation].
    #[arg(long, value_name = "P", value_parser = nonnegative, allow_negative_numbers = true)]
    pub perturbation: Option<f64>,
}

impl GenerateOpts {
    /// The library's demonstration options.
    pub(crate) fn options(&self) -> DemoOptions {
        DemoOptions {
            count: self.count,
            noise: self.noise,
            seed: self.seed,
            perturbation: self.perturbation,
        }
    }

    pub(crate) fn spec(&self, sc: &d3g::scenario::Scenario) -> DemoSpec {
        self.options().spec(sc)
    }
}

/// Learning options (defaults from the scenario's `[learning]` table where it has them).
#[derive(Debug, Clone, Args)]
pub struct LearnOpts {
    /// Gradient each robot descends [default: the scenario's learning.grad, else local].
    #[arg(long, value_enum)]
    pub grad: Option<GradArg>,
    /// Update rule [default: learning.optimizer, else gauss-newton (adam with --grad full)].
    #[arg(long, value_enum)]
    pub optimizer: Option<OptimizerArg>,
    /// Learning rate η [default: the scenario's learning.lr].
    #[arg(long, value_name = "ETA", value_parser = positive_finite, allow_negative_numbers = true)]
    pub lr: Option<f64>,
    /// Learning iterations [default: learning.iters].
    #[arg(long, value_name = "K")]
    pub iters: Option<usize>,
    /// Backward (diff-KKT) linear solver [default: direct; block-jacobi with --transport
    /// zenoh].
    #[arg(long, value_enum)]
    pub backward: Option<BackwardArg>,
    /// Forward Nash solver [default: learning.solver, else newton; with --transport zenoh
    /// a distributed one: learning.solver if it is, else best-response].
    #[arg(long, value_enum)]
    pub solver: Option<SolverArg>,
    /// `in-process` (robots' agents in this process: fibers with `--threads 1`, else
    /// threads) or `zenoh` (one `d3g agent` process per robot on this machine, loopback
    /// TCP; distributed solvers only).
    #[arg(long, value_enum, default_value_t = TransportArg::InProcess)]
    pub transport: TransportArg,
    /// With `--transport zenoh`: seconds a robot waits for a neighbour's message (and for
    /// the start-up handshake) before it declares the neighbour lost.
    #[arg(long, value_name = "SECONDS", value_parser = positive_finite, default_value_t = 5.0)]
    pub timeout: f64,
    /// Stop when the total loss is at most this.
    #[arg(long, value_name = "X", value_parser = nonnegative, default_value_t = 0.0, allow_negative_numbers = true)]
    pub loss_tol: f64,
    /// Stop when no parameter moves by more than this over a step (relative to
    /// max(1, |θ|)); 0: never.
    #[arg(long, value_name = "X", value_parser = nonnegative, default_value_t = d3g::learn::DEFAULT_PARAM_TOL, allow_negative_numbers = true)]
    pub param_tol: f64,
    /// Stop when the total loss fell by at most this fraction of itself over the last 10
    /// steps; 0: never.
    #[arg(long, value_name = "X", value_parser = nonnegative, default_value_t = d3g::learn::DEFAULT_LOSS_STALL, allow_negative_numbers = true)]
    pub loss_stall: f64,
    /// Which steps are taken: `safe` (only where the forward and backward solves converge
    /// and the total loss rises by at most 0.1 %; else halved back) or `plain` (the
    /// paper's, unsafe: every step unless the forward solve broke) [default:
    /// learning.step_rule, else safe].
    #[arg(long, value_name = "RULE")]
    pub step_rule: Option<d3g::learn::StepRule>,
    /// Robots computing at once: the distributed solvers' agents, newton's KKT evaluations
    /// split by robot, and (newton with `direct`) the demonstrations solved at once (the
    /// results do not depend on it) [default: the machine's cores].
    #[arg(long, value_name = "N", value_parser = at_least_one)]
    pub threads: Option<usize>,
    /// Iteration (newton) or round limit of each forward solve within learning
    /// [default: newton 300, best-response 2000, gradient-play 5000].
    #[arg(long, value_name = "N", value_parser = at_least_one)]
    pub max_iters: Option<usize>,
    /// Round limit of each iterative backward solve (block-jacobi, network-flow)
    /// [default: 20000; network-flow variants 200].
    #[arg(long, value_name = "N", value_parser = at_least_one)]
    pub max_rounds: Option<usize>,
    /// What the demonstrations observe, an inline TOML table replacing learning.observe,
    /// e.g. '{ states = ["px", "py"], controls = false, noise = { px = 0.05, py = 0.05 },
    /// missing = 0.2, seed = 1 }' (generated demonstrations get its mask and noise,
    /// loaded ones its mask; the noise gives the loss weights 1/σ²).
    #[arg(long, value_name = "TOML")]
    pub observe: Option<String>,
    /// Initial-state components learned per demonstration, comma-separated (replaces
    /// learning.unknown_x0), e.g. v,heading.
    #[arg(long, value_name = "NAMES")]
    pub unknown_x0: Option<String>,
}

impl LearnOpts {
    /// The scenario with `--observe` and `--unknown-x0` written into its `[learning]`
    /// settings (checked against its models).
    pub(crate) fn with_overrides(&self, loaded: &Loaded) -> Result<Loaded> {
        let mut sc = loaded.scenario.clone();
        if let Some(text) = &self.observe {
            sc.learning.observe = d3g::scenario::parse_observation(text, "--observe", &sc.game)?;
        }
        if let Some(text) = &self.unknown_x0 {
            sc.learning.unknown_x0 =
                d3g::scenario::parse_unknown_x0(text, "--unknown-x0", &sc.game)?;
        }
        Ok(Loaded {
            scenario: sc,
            origin: loaded.origin.clone(),
            spec: loaded.spec.clone(),
        })
    }

    /// The library's learning options for scenario `sc` (whose `learning.solver` is the
    /// default forward solver, unless the transport needs a distributed one).
    pub(crate) fn options(&self, sc: &d3g::scenario::Scenario) -> LearnOptions {
        let zenoh = self.transport == TransportArg::Zenoh;
        let backward = self.backward.unwrap_or(if zenoh {
            BackwardArg::BlockJacobi
        } else {
            BackwardArg::Direct
        });
        let solver = match self.solver {
            Some(s) => Some(s.into()),
            None if zenoh && !sc.learning.solver.is_distributed() => {
                Some(d3g::forward::SolverKind::BestResponse)
            }
            None => None,
        };
        LearnOptions {
            grad: self.grad.map(Into::into),
            optimizer: self.optimizer.map(Into::into),
            lr: self.lr,
            iters: self.iters,
            backward: backward.into(),
            solver,
            loss_tol: self.loss_tol,
            param_tol: self.param_tol,
            loss_stall: self.loss_stall,
            step_rule: self.step_rule,
            threads: self.threads,
            max_iters: self.max_iters,
            max_rounds: self.max_rounds,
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
    /// Output directory [default: out/<scenario name>]. d3g replaces only its own files
    /// there (the previous run's, named in `.d3g-manifest`), after writing all new ones.
    #[arg(short = 'o', long = "out", value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Write into an output folder that holds files d3g did not write (they are never
    /// removed or replaced).
    #[arg(long, help = crate::outdir::FORCE_HELP)]
    pub force: bool,
    /// No progress and no summary on the terminal (warnings and errors still go to stderr).
    #[arg(short, long)]
    pub quiet: bool,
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
    /// Output directory [default: out/<scenario name>]. d3g replaces only its own files
    /// there (the previous run's, named in `.d3g-manifest`), after writing all new ones.
    #[arg(short = 'o', long = "out", value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Write into an output folder that holds files d3g did not write (they are never
    /// removed or replaced).
    #[arg(long, help = crate::outdir::FORCE_HELP)]
    pub force: bool,
    /// No progress and no summary on the terminal (warnings and errors still go to stderr).
    #[arg(short, long)]
    pub quiet: bool,
    /// After learning, drive the generalisation scene closed loop with the learned game
    /// (horizon T, 1 cm process noise per step, 10 % model mismatch, seed 1; as
    /// `d3g drive … --generalize`) and write executed.csv, drive.json, drive.png/.svg/.gif.
    #[arg(long)]
    pub drive: bool,
}

pub(crate) fn generate_demos(loaded: &Loaded, spec: &DemoSpec) -> Result<Vec<Demo>> {
    pipeline::generate_demos(&loaded.scenario, spec).map_err(|e| anyhow!("{}: {e}", loaded.origin))
}

pub(crate) fn spec_text(spec: &DemoSpec) -> String {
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
    let path = args.output.clone().unwrap_or_else(|| {
        PathBuf::from("out")
            .join(safe_name(&sc.name))
            .join("demos.csv")
    });
    demo_io::format_of(&path)?;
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

/// Runs `d3g learn`.
pub fn run_learn(args: &LearnArgs) -> Result<Verdict> {
    let loaded = args.learn.with_overrides(&load(&args.scenario)?)?;
    let inputs: Vec<_> = scenario_input(&args.scenario)
        .into_iter()
        .chain([input(&args.demos, "demonstration file")])
        .collect();
    let out = OutputDir::begin(&out_dir(&args.out, &loaded), &inputs, args.force)?;
    preflight(&loaded)?;
    let demos = demo_io::read(&args.demos, &loaded.scenario.game)?;
    let source = DemoSource {
        file: Some(args.demos.display().to_string()),
        generated: None,
    };
    let fit = FitFigure {
        progress: !args.quiet,
        ..FitFigure::LEARN
    };
    let mut learned = learn(&loaded, demos, source, &args.learn, fit.progress)?;
    let summary = write_learning(&loaded, &mut learned, &out, &[], fit)?;
    out.commit()?;
    summary.print(args.quiet);
    Ok(Verdict::of(
        learned.result.stop == StopReason::Interrupted,
        learned.converged(),
    ))
}

/// The checks to make before any work, with the scenario's origin in the message.
pub(crate) fn preflight(loaded: &Loaded) -> Result<()> {
    pipeline::preflight(&loaded.scenario).map_err(|e| anyhow!("{}: {e}", loaded.origin))
}

/// Learns from `demos` with the command line's options, with a progress bar or log lines
/// on stderr if `progress`; Ctrl-C ends learning after the current iteration.
pub(crate) fn learn(
    loaded: &Loaded,
    demos: Vec<Demo>,
    source: DemoSource,
    opts: &LearnOpts,
    progress: bool,
) -> Result<Learned> {
    let sc = &loaded.scenario;
    let settings = opts.options(sc).settings(sc);
    if opts.transport == TransportArg::Zenoh {
        let timeout = std::time::Duration::from_secs_f64(opts.timeout);
        return crate::processes::learn(loaded, demos, source, &settings, timeout, progress);
    }
    let bar = Progress::new(settings.max_iters, progress);
    let learned = pipeline::learn(sc, &loaded.origin, demos, source, &settings, &mut |rec| {
        bar.observe(rec);
        !interrupted()
    });
    bar.finish();
    learned.map_err(|e| anyhow!("{}: {e}", loaded.origin))
}

/// The output folder: `-o`, else `out/<scenario name>` with the name made file-name safe.
pub(crate) fn out_dir(out: &Option<PathBuf>, loaded: &Loaded) -> PathBuf {
    out.clone()
        .unwrap_or_else(|| PathBuf::from("out").join(safe_name(&loaded.scenario.name)))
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
