//! `d3g solve`: the forward solve of a scenario and its output files.

use crate::io::{write_csv, write_json};
use crate::load::load;
use crate::outdir::{scenario_input, OutputDir, SOLVE_FILES as FILES};
use crate::output::{solution_scene, trajectories, trajectory_table, SolutionRecord};
use crate::plot::plot_trajectories;
use anyhow::{anyhow, Context, Result};
use clap::{Args, ValueEnum};
use d3g::forward::{solve, ForwardSettings, Solution, SolverKind};
use std::path::{Path, PathBuf};

/// Forward solver names on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SolverArg {
    /// Paper Algorithm 3: distributed gradient play on the reduced costs.
    GradientPlay,
    /// Distributed: per-robot Newton with neighbours fixed, Jacobi rounds.
    BestResponse,
    /// Centralised Newton on the joint KKT system.
    Newton,
}

impl From<SolverArg> for SolverKind {
    fn from(s: SolverArg) -> Self {
        match s {
            SolverArg::GradientPlay => SolverKind::GradientPlay,
            SolverArg::BestResponse => SolverKind::BestResponse,
            SolverArg::Newton => SolverKind::Newton,
        }
    }
}

pub(crate) fn positive_finite(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        Ok(_) => Err("must be a positive finite number".into()),
        Err(e) => Err(e.to_string()),
    }
}

pub(crate) fn at_least_one(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(0) => Err("must be at least 1".into()),
        Ok(v) => Ok(v),
        Err(e) => Err(e.to_string()),
    }
}

/// The forward solver and its settings, as `d3g solve` and `d3g agent` take them.
#[derive(Debug, Clone, Args)]
pub struct SolverOptions {
    /// Forward solver.
    #[arg(long, value_enum, default_value_t = SolverArg::Newton)]
    pub solver: SolverArg,
    /// Iteration (newton) or round (distributed solvers) limit [default: per solver].
    #[arg(long, value_name = "N", value_parser = at_least_one)]
    pub max_iters: Option<usize>,
    /// Tolerance [default: 1e-9]: newton and best-response stop when the KKT residual
    /// ||K||∞ is at most this, gradient-play when its reduced gradient is.
    #[arg(long, value_name = "X", value_parser = positive_finite)]
    pub tol: Option<f64>,
    /// best-response: `jacobi` (everyone responds at once) or `colored` (colour class by
    /// colour class of the graph, Gauss–Seidel) [default: jacobi; newton's warm-up:
    /// colored, then jacobi if those rounds diverge].
    #[arg(long, value_name = "SWEEP", value_parser = parse_sweep)]
    pub sweep: Option<d3g::forward::Sweep>,
}

impl SolverOptions {
    /// The forward settings these options select.
    pub fn settings(&self) -> ForwardSettings {
        let mut settings = ForwardSettings::for_solver(self.solver.into());
        if let Some(n) = self.max_iters {
            settings = settings.with_max_iters(n);
        }
        if let Some(t) = self.tol {
            settings = settings.with_tol(t);
        }
        if let Some(w) = self.sweep {
            settings = settings.with_sweep(w);
        }
        settings
    }

    /// The same options as command-line arguments (for `d3g agent` children).
    pub fn to_args(&self) -> Vec<String> {
        let mut a = vec![
            "--solver".to_string(),
            SolverKind::from(self.solver).name().to_string(),
        ];
        if let Some(n) = self.max_iters {
            a.extend(["--max-iters".into(), n.to_string()]);
        }
        if let Some(t) = self.tol {
            // `{:e}` of an f64 parses back to the same value.
            a.extend(["--tol".into(), format!("{t:e}")]);
        }
        if let Some(w) = self.sweep {
            let name = match w {
                d3g::forward::Sweep::Jacobi => "jacobi",
                d3g::forward::Sweep::Colored => "colored",
            };
            a.extend(["--sweep".into(), name.into()]);
        }
        a
    }
}

/// How the robots of a distributed solve run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ValueEnum)]
pub enum TransportArg {
    /// Every robot an agent on a thread of this process.
    #[default]
    InProcess,
    /// One `d3g agent` child process per robot, talking zenoh over loopback TCP.
    Zenoh,
}

/// Options of `d3g solve`.
#[derive(Debug, Args)]
pub struct SolveArgs {
    /// Built-in scenario name (see `d3g scenarios`) or path to a scenario TOML file.
    #[arg(default_value = "lq-formation")]
    pub scenario: String,
    /// The forward solver and its settings.
    #[command(flatten)]
    pub solver: SolverOptions,
    /// Output directory [default: out/<scenario name>].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Write into an output folder that holds files d3g did not write (they are never
    /// removed or replaced).
    #[arg(long, help = crate::outdir::FORCE_HELP)]
    pub force: bool,
    /// `in-process` (robots in this process: fibers with `--threads 1`, else threads) or
    /// `zenoh` (one `d3g agent` process per robot on this machine, loopback TCP;
    /// distributed solvers only).
    #[arg(long, value_enum, default_value_t = TransportArg::InProcess)]
    pub transport: TransportArg,
    /// Robots computing at once: the distributed solvers' agents (in-process), and
    /// newton's KKT evaluations split by robot (the result does not depend on it)
    /// [default: the machine's cores].
    #[arg(long, value_name = "N", value_parser = at_least_one)]
    pub threads: Option<usize>,
    /// With `--transport zenoh`: seconds a robot waits for a neighbour's message (and for
    /// the start-up handshake) before it declares the neighbour lost.
    #[arg(long, value_name = "SECONDS", value_parser = positive_finite, default_value_t = 5.0)]
    pub timeout: f64,
}

fn parse_sweep(s: &str) -> Result<d3g::forward::Sweep, String> {
    s.parse()
}

/// Runs `d3g solve`; returns whether the solver converged.
pub fn run(args: &SolveArgs) -> Result<bool> {
    let loaded = load(&args.scenario)?;
    let (sc, origin) = (&loaded.scenario, loaded.origin.as_str());
    let game = &sc.game;
    let settings = args
        .solver
        .settings()
        .with_execution(d3g::pipeline::execution(args.threads));
    if let Some(w) = crate::limits::sweep_warning(args.solver.sweep, settings.solver) {
        eprintln!("{w}");
    }
    crate::limits::announce("solving", game);
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out").join(crate::outdir::safe_name(&sc.name)));
    // Checked and locked before any work; the files are put in place at the end, as a set
    // of their own beside a learning run's.
    let inputs: Vec<_> = scenario_input(&args.scenario).into_iter().collect();
    let set = OutputDir::begin_kind(&out, &inputs, "solve", args.force)?;
    let sol = match args.transport {
        TransportArg::InProcess => {
            solve(game, &settings, None).map_err(|e| anyhow!("{origin}: {e}"))?
        }
        TransportArg::Zenoh => crate::processes::solve(
            &loaded,
            &settings,
            &args.solver,
            std::time::Duration::from_secs_f64(args.timeout),
        )?,
    };

    let staging = set.path();
    let trajs = trajectories(game, &sol);
    let (header, rows) = trajectory_table(game, &trajs);
    write_csv(&staging.join(FILES[0]), &header, &rows)?;
    write_json(
        &staging.join(FILES[1]),
        &SolutionRecord::new(&sc.name, origin, game, &settings, &sol),
    )?;
    let title = format!("{} — {} ({})", sc.name, sol.solver, sol.status);
    let scene = solution_scene(game, &trajs, title);
    for name in &FILES[2..] {
        plot_trajectories(&staging.join(name), &scene)
            .with_context(|| format!("plotting {}", out.join(name).display()))?;
    }
    set.commit()?;
    let files: Vec<PathBuf> = FILES.iter().map(|n| out.join(n)).collect();

    print_summary(&sc.name, origin, &settings, &sol, &files, &out);
    if !sol.status.is_converged() {
        eprintln!(
            "warning: {origin}: {} did not converge ({}; ||K||∞ = {:.3e} > tol {:.1e}); files written anyway",
            sol.solver, sol.status, sol.residual, settings.tol()
        );
    }
    Ok(sol.status.is_converged())
}

/// The summary `d3g solve` prints: status, costs, traffic and the files written.
fn print_summary(
    name: &str,
    origin: &str,
    settings: &ForwardSettings,
    sol: &Solution,
    files: &[PathBuf],
    out: &Path,
) {
    let unit = match (sol.solver.is_distributed(), sol.iterations == 1) {
        (true, true) => "round",
        (true, false) => "rounds",
        (false, true) => "iteration",
        (false, false) => "iterations",
    };
    println!("{name} ({origin}), solver {}", sol.solver);
    println!(
        "  status: {} ({} {unit}), ||K||∞ = {:.3e} (tol {:.1e}), {:.3} s",
        sol.status,
        sol.iterations,
        sol.residual,
        settings.tol(),
        sol.seconds
    );
    if sol.costs.len() <= 8 {
        let costs: Vec<String> = sol.costs.iter().map(|c| format!("{c:.6}")).collect();
        println!("  costs: {}", costs.join(", "));
    } else {
        let (lo, hi) = sol
            .costs
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &c| {
                (l.min(c), h.max(c))
            });
        let total: f64 = sol.costs.iter().sum();
        println!(
            "  costs: {} robots, total {total:.6}, min {lo:.6}, max {hi:.6} (all in solution.json)",
            sol.costs.len()
        );
    }
    if sol.solver.is_distributed() {
        let t = &sol.traffic;
        println!(
            "  traffic: {} messages, {} bytes ({} consensus messages), {} rounds",
            t.messages, t.bytes, t.consensus_messages, t.rounds
        );
    }
    let names: Vec<String> = files
        .iter()
        .map(|f| {
            f.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        })
        .collect();
    println!("  wrote: {} in {}", names.join(", "), out.display());
}
