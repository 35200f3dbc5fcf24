//! The files and the printed summary of a learning run (`d3g learn`, and `d3g run`'s
//! learning stage): learned.toml, history.csv, learn.json, loss and fit figures.

use crate::figures::fit_scene;
use crate::io::{ensure_dir, write_atomic, write_json};
use crate::learn_cmd::logln;
use crate::load::Loaded;
use crate::outdir::OutputDir;
use crate::plot::{plot_loss, plot_trajectories};
use anyhow::{Context, Result};
use d3g::learn::StopReason;
use d3g::pipeline::report::{fmt_value, stop_name};
use d3g::pipeline::{Learned, ParamRecord};
use std::path::Path;

/// Which fit figure is drawn and whether learning shows progress.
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

/// A command's text for the terminal: the summary (stdout) and its warnings (stderr).
#[derive(Debug, Default)]
pub(crate) struct Summary {
    /// Lines for stdout.
    pub log: String,
    /// `warning: …` lines for stderr.
    pub warnings: Vec<String>,
}

impl Summary {
    /// Prints the summary (unless `quiet`) and the warnings.
    pub fn print(&self, quiet: bool) {
        if !quiet {
            print!("{}", self.log);
        }
        for w in &self.warnings {
            eprintln!("{w}");
        }
    }
}

/// Writes the learning files into the output folder (listing `extra_files`, already
/// written, first in the record) and returns the summary to print.
pub(crate) fn write_learning(
    loaded: &Loaded,
    learned: &mut Learned,
    dir: &OutputDir,
    extra_files: &[&str],
    fit: FitFigure,
) -> Result<Summary> {
    let out = dir.path();
    let sc = &loaded.scenario;
    let game = &sc.game;
    let settings = &learned.settings;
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
    let what = learned.demo_text();
    write_atomic(&file("learned.toml"), learned.learned_toml(sc).as_bytes())?;
    let history = &learned.result.history;
    let csv = d3g_formats::records::history_csv(game, history)
        .map_err(|e| anyhow::anyhow!("cannot encode history.csv: {e}"))?;
    write_atomic(&file("history.csv"), &csv)?;

    let m = game.robots.len();
    let mut series = vec![(
        "total".to_string(),
        history.iter().map(|h| h.total).collect::<Vec<f64>>(),
    )];
    if m <= 12 {
        series.extend((0..m).map(|i| {
            (
                format!("robot {i}"),
                history.iter().map(|h| h.losses[i]).collect(),
            )
        }));
    }
    let loss_title = format!(
        "{}: loss ({}, {}, lr {}, {} backward)",
        sc.name,
        settings.mode,
        settings.optimizer,
        short(settings.lr),
        settings.backward.solver
    );
    for n in ["loss.png", "loss.svg"] {
        plot_loss(&file(n), &series, &loss_title).with_context(|| format!("plotting {n}"))?;
    }
    let scene = fit_scene(
        &sc.name,
        game,
        &learned.demos,
        &learned.fits,
        &learned.initial,
        fit.footprints,
    );
    for n in [fit.png, fit.svg] {
        plot_trajectories(&file(n), &scene).with_context(|| format!("plotting {n}"))?;
    }
    let mut files: Vec<String> = extra_files.iter().map(|s| s.to_string()).collect();
    files.extend(names.iter().map(|s| s.to_string()));
    learned.record.files = files;
    write_json(&file("learn.json"), &learned.record)?;
    Ok(summary(loaded, learned, &what, dir.target(), fit))
}

/// A setting as written (`0.5`), in exponent form when very large or small (`1e300`, not a
/// 301-digit integer).
fn short(v: f64) -> String {
    if v == 0.0 || (1e-4..1e6).contains(&v.abs()) {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

/// The printed summary of a learning run, with its warnings.
fn summary(loaded: &Loaded, learned: &Learned, what: &str, out: &Path, fit: FitFigure) -> Summary {
    let (sc, origin) = (&loaded.scenario, loaded.origin.as_str());
    let (settings, rec) = (&learned.settings, &learned.record);
    let mut log = String::new();
    logln!(log, "{} ({origin}): learned from {what}", sc.name);
    logln!(
        log,
        "  settings: grad {}, optimizer {}, lr {}, {} iterations, backward {}, forward {}, steps {}",
        settings.mode,
        settings.optimizer,
        short(settings.lr),
        settings.max_iters,
        settings.backward.solver,
        settings.forward.solver,
        settings.step_rule
    );
    param_table(&rec.parameters, &mut log);
    logln!(
        log,
        "  loss: {:.4e} -> {:.4e} (drop {:.3e}x) after {} iterations, stopped: {}; rejected steps: {}",
        rec.loss.initial,
        rec.loss.last,
        rec.loss.drop,
        rec.iterations,
        stop_name(learned.result.stop),
        learned.rejected()
    );
    let t = &rec.timing;
    logln!(
        log,
        "  max relative parameter error {:.3e}; {:.2} s ({:.2} ms/iteration: forward {:.2} s, backward {:.2} s)",
        rec.max_relative_error,
        t.seconds,
        t.per_iteration_ms,
        t.forward_seconds,
        t.backward_seconds
    );
    logln!(
        log,
        "  wrote: {} in {}",
        rec.files.join(", "),
        out.display()
    );
    let last = learned.last();
    let mut warnings = Vec::new();
    for f in &rec.status.failed_demos {
        warnings.push(format!(
            "warning: {origin}: demonstration {}: {} in {} evaluation(s) of learning (first: evaluation {}); such an evaluation has no loss and is not used",
            f.demo, f.reason, f.evaluations, f.first_evaluation
        ));
    }
    if learned.result.stop == StopReason::SolverFailure && learned.rejected() > 0 {
        warnings.push(format!(
            "warning: {origin}: learning stopped after iteration {}: every step from there broke the forward solve (halved {} times; {} rejected steps in all); the files hold the last good parameters",
            rec.iterations,
            d3g::learn::driver::halvings(settings.step_rule),
            learned.rejected()
        ));
    } else if matches!(
        learned.result.stop,
        StopReason::ForwardNotConverged
            | StopReason::BackwardNotConverged
            | StopReason::LossIncrease
    ) {
        warnings.push(format!(
            "warning: {origin}: learning stopped after iteration {}: the safe step rule refused every step from there ({}; halved {} times; {} rejected steps in all); the files hold the last good parameters",
            rec.iterations,
            stop_name(learned.result.stop),
            d3g::learn::driver::halvings(settings.step_rule),
            learned.rejected()
        ));
    } else if learned.result.stop == StopReason::SolverFailure && last.forward_status.is_converged()
    {
        warnings.push(format!(
            "warning: {origin}: learning stopped at iteration {}: the loss is not finite (see the demonstration warnings); files written anyway",
            rec.iterations
        ));
    } else if learned.forward_failed() {
        warnings.push(format!(
            "warning: {origin}: the forward solve did not converge at the last iteration ({}); files written anyway",
            last.forward_status
        ));
    }
    let bad_bwd = learned.backward_misses();
    if learned.backward_failed() {
        warnings.push(format!(
            "warning: {origin}: the backward solve ({}) did not converge at the last iteration ({}); files written anyway",
            settings.backward.solver, last.backward_status
        ));
    } else if bad_bwd > 0 {
        warnings.push(format!(
            "warning: {origin}: the backward solve ({}) did not converge in {bad_bwd} of {} iterations (inexact gradients there)",
            settings.backward.solver,
            learned.result.history.len()
        ));
    }
    if let Some(s) = learned.fit_failure() {
        warnings.push(format!(
            "warning: {origin}: a forward solve for {} did not converge ({s})",
            fit.png
        ));
    }
    if learned.result.stop == StopReason::Interrupted {
        warnings.push(format!(
            "warning: {origin}: interrupted (Ctrl-C) after iteration {}; the files hold the parameters reached",
            rec.iterations
        ));
    }
    for p in rec.parameters.iter().filter(|p| p.zero_gradient) {
        warnings.push(format!(
            "warning: {origin}: robot {} {}: its gradient was exactly 0 in all {} evaluations: the loss does not depend on it (it cancels out of the robot's equilibrium conditions), so the demonstrations cannot determine it (initial {}, learned {})",
            p.robot,
            p.name,
            learned.result.history.len(),
            fmt_value(p.init),
            fmt_value(p.learned)
        ));
    }
    Summary { log, warnings }
}
