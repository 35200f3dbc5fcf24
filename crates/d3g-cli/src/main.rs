//! `d3g`: solve, learn and plot multi-robot dynamic games from the command line.
//!
//! Commands and output files are documented in `docs/cli.md`. Exit codes: 0 success,
//! 1 error (bad usage, bad scenario, I/O), 2 the solver did not converge (files still
//! written), 3 a robot was lost or unreachable (`d3g agent`, `--transport zenoh`; no result
//! files), 130 Ctrl-C ended learning (the results reached are written), 141 stdout was
//! closed by its reader (`d3g scenarios | head`).

mod agent;
mod bench;
mod demo_io;
mod drive_cmd;
mod experiment;
mod figures;
mod gif_palette;
mod io;
mod learn_cmd;
mod learn_joint;
mod learn_out;
mod limits;
mod load;
mod outdir;
mod output;
mod plot;
mod processes;
mod solve;
mod tracks;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Learn multi-robot coordination as open-loop Nash equilibria of dynamic games.
#[derive(Parser)]
#[command(name = "d3g", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Solve a scenario forward (its open-loop Nash equilibrium) and write the trajectory,
    /// a solution summary and plots.
    Solve(solve::SolveArgs),
    /// List the built-in scenarios.
    Scenarios,
    /// Generate demonstrations from a scenario's true parameters and write them to a file
    /// (.csv, .json, .npy or .npz).
    Demo(learn_cmd::DemoArgs),
    /// Learn every robot's parameters from demonstrations (paper Algorithm 1), starting from
    /// the scenario's `init` values; write the learned values, history and plots.
    Learn(learn_cmd::LearnArgs),
    /// Learn several games (scenarios with their demonstrations) together from a study
    /// file, one unknown per parameter they share; write each game's learned.toml and the
    /// shared values.
    LearnJoint(learn_joint::JointArgs),
    /// The main job in one command: generate demonstrations, learn from them, print true vs
    /// learned parameters, solve the scenario's generalisation scene with the learned game
    /// and write everything (learn.png, generalize.png, loss.png, motion.gif, report.json)
    /// into out/<scenario>. `d3g run all` runs the five experiments and writes
    /// out/summary.md.
    Run(learn_cmd::RunArgs),
    /// Drive the team closed loop with its (learned) game: every robot re-plans from its
    /// measured state with its neighbours at every control step, in the built-in plant
    /// (noise, mismatch, lost robots); writes executed.csv, drive.json, drive.png, drive.gif.
    Drive(drive_cmd::DriveArgs),
    /// Benchmarks: forward-solve and learning-iteration time against the number of robots.
    Bench(bench::BenchArgs),
    /// Real pedestrian tracks (ETH/UCY format): learn shared cost parameters from track
    /// files (`tracks learn`) and predict a scene's windows against constant velocity
    /// (`tracks predict`).
    Tracks(tracks::TracksArgs),
    /// Run one robot of a distributed solve as this process, talking zenoh (TCP) to its
    /// graph neighbours; writes only this robot's results (agent.json, trajectory.csv).
    Agent(agent::AgentArgs),
}

/// Exit code when a solver stopped without converging.
const NOT_CONVERGED: u8 = 2;

/// How a learning command ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Every solve converged.
    Converged,
    /// Some solve did not converge (files still written).
    NotConverged,
    /// Ctrl-C ended learning after an iteration (files written).
    Interrupted,
}

impl Verdict {
    /// The verdict of a learning run: Ctrl-C ended it if `interrupted`; its solves all
    /// converged if `converged`.
    pub fn of(interrupted: bool, converged: bool) -> Verdict {
        if interrupted {
            Verdict::Interrupted
        } else if converged {
            Verdict::Converged
        } else {
            Verdict::NotConverged
        }
    }

    /// The worse of two verdicts.
    pub fn and(self, other: Verdict) -> Verdict {
        use Verdict::*;
        match (self, other) {
            (Interrupted, _) | (_, Interrupted) => Interrupted,
            (NotConverged, _) | (_, NotConverged) => NotConverged,
            _ => Converged,
        }
    }

    fn code(self) -> ExitCode {
        match self {
            Verdict::Converged => ExitCode::SUCCESS,
            Verdict::NotConverged => ExitCode::from(NOT_CONVERGED),
            Verdict::Interrupted => outdir::interrupted_exit(),
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    limits::init()?;
    match cli.command {
        Command::Solve(args) => Ok(if solve::run(&args)? {
            Verdict::Converged
        } else {
            Verdict::NotConverged
        }
        .code()),
        Command::Drive(args) => Ok(if drive_cmd::run(&args)? {
            ExitCode::SUCCESS
        } else {
            ExitCode::from(NOT_CONVERGED)
        }),
        Command::Bench(args) => {
            bench::run(&args)?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Demo(args) => {
            learn_cmd::run_demo(&args)?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Learn(args) => {
            outdir::catch_ctrl_c();
            Ok(learn_cmd::run_learn(&args)?.code())
        }
        Command::LearnJoint(args) => {
            outdir::catch_ctrl_c();
            Ok(learn_joint::run(&args)?.code())
        }
        Command::Run(args) => {
            outdir::catch_ctrl_c();
            Ok(experiment::run(&args)?.code())
        }
        Command::Agent(args) => {
            agent::run(&args)?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Tracks(args) => {
            outdir::catch_ctrl_c();
            tracks::run(&args)?;
            // Stopped by Ctrl-C or SIGTERM (results written): not a plain success.
            Ok(if outdir::interrupted() {
                outdir::interrupted_exit()
            } else {
                ExitCode::SUCCESS
            })
        }
        Command::Scenarios => {
            list_scenarios();
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn list_scenarios() {
    let all = d3g::scenario::builtins();
    let width = all.iter().map(|(n, _)| n.len()).max().unwrap_or(0);
    for (name, _) in &all {
        let about = match d3g::scenario::builtin(name) {
            Some(Ok(s)) => load::first_line(&s.description).to_string(),
            Some(Err(e)) => format!("(does not parse: {:#})", load::scenario_error(e)),
            None => String::new(),
        };
        println!("{name:width$}  {about}");
    }
}

/// Exit code of a command whose stdout was closed by its reader: 128 + SIGPIPE, what a
/// shell reports for a program the signal ended.
const CLOSED_STDOUT: i32 = 141;

/// Ends the process quietly with [`CLOSED_STDOUT`] when printing to a closed stdout fails
/// (`d3g scenarios | head`), instead of a panic and a backtrace. Rust ignores SIGPIPE, so
/// the write returns an error and `println!` panics; the signal's default action is not
/// restored, because a `d3g agent` must see a closed TCP connection as an error, not die.
/// Result files are written atomically, so stopping here leaves none half-written.
fn exit_quietly_on_closed_stdout() {
    let report = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let payload = info.payload();
        let message = payload
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| payload.downcast_ref::<&str>().copied())
            .unwrap_or("");
        if message.starts_with("failed printing to stdout") && message.contains("Broken pipe") {
            std::process::exit(CLOSED_STDOUT);
        }
        report(info)
    }));
}

fn main() -> ExitCode {
    exit_quietly_on_closed_stdout();
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let _ = e.print();
            // Help and version requests are not errors; bad usage exits with 1 (2 means
            // "did not converge").
            return if e.use_stderr() {
                ExitCode::from(1)
            } else {
                ExitCode::SUCCESS
            };
        }
    };
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            if e.downcast_ref::<agent::NetFailure>().is_some() {
                ExitCode::from(agent::NETWORK_FAILURE)
            } else {
                ExitCode::from(1)
            }
        }
    }
}
