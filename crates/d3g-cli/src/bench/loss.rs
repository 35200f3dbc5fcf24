//! `d3g bench loss`: learning-loss curves of D3G against IKKT per scenario, like the
//! paper's Fig. 8 ("Comparison of learning loss"): D3G's total and per-robot loss per
//! iteration, IKKT's loss (its learned θ evaluated by forward solves) and both methods'
//! parameter error.

use super::{command_line, Machine};
use crate::io::{cell, ensure_dir, with_atomic_path, write_atomic, write_csv, write_json};
use anyhow::{anyhow, bail, Result};
use clap::Args;
use d3g::backward::{BackwardKind, BackwardSettings};
use d3g::baselines::{ikkt, IkktSettings};
use d3g::demo::{generate, Demo, DemoSpec};
use d3g::forward::ForwardSettings;
use d3g::game::Game;
use d3g::learn::{LearnSettings, Learner};
use d3g::scenario::Scenario;
use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::Once;
use std::time::Instant;

fn backward_arg(s: &str) -> Result<BackwardKind, String> {
    s.parse()
}

/// Options of `d3g bench loss`.
#[derive(Debug, Args)]
pub struct LossArgs {
    /// Built-in scenario names (see `d3g scenarios`) or paths to scenario TOML files;
    /// names that are neither are skipped with a message.
    #[arg(default_values_t = ["swap".to_string(), "formation-gap".to_string(),
          "payload".to_string(), "formation-hetero".to_string()])]
    pub scenarios: Vec<String>,
    /// D3G's backward solver (the gradient, hence the curve, is the same for every solver
    /// that converges).
    #[arg(long, value_parser = backward_arg, default_value = "direct")]
    pub backward: BackwardKind,
    /// Learning iterations of D3G [default: the scenario's learning.iters].
    #[arg(long)]
    pub iters: Option<usize>,
    /// Output directory.
    #[arg(long, value_name = "DIR", default_value = "bench")]
    pub out: PathBuf,
}

/// One scenario's outcome.
#[derive(Debug, Clone, Serialize)]
struct ScenarioResult {
    scenario: String,
    robots: usize,
    horizon: usize,
    demonstrations: usize,
    noise: f64,
    learnable: Vec<String>,
    truth: Vec<f64>,
    init: Vec<f64>,
    d3g: D3gResult,
    ikkt: IkktOutcome,
}

#[derive(Debug, Clone, Serialize)]
struct D3gResult {
    mode: String,
    optimizer: String,
    lr: f64,
    forward: &'static str,
    backward: &'static str,
    iterations: usize,
    stop: String,
    initial_loss: f64,
    final_loss: f64,
    final_param_error: f64,
    learned: Vec<f64>,
    seconds: f64,
    loss: Vec<f64>,
    robot_losses: Vec<Vec<f64>>,
    param_error: Vec<f64>,
}

#[derive(Debug, Clone, Serialize)]
struct IkktOutcome {
    status: String,
    iterations: usize,
    kkt_residual: f64,
    loss: Option<f64>,
    robot_losses: Option<Vec<f64>>,
    param_error: f64,
    learned: Vec<f64>,
    seconds: f64,
}

#[derive(Serialize)]
struct Report<'a> {
    command: String,
    machine: &'a Machine,
    param_error: &'static str,
    scenarios: &'a [ScenarioResult],
    skipped: &'a [(String, String)],
}

const PARAM_ERROR: &str = "root mean square over all learnable parameters of all robots of \
    the relative error (θ_k − θ*_k) / |θ*_k|";

/// Learnable values of all robots, flattened, with their names.
fn learnable(game: &Game, thetas: &[Vec<f64>]) -> (Vec<String>, Vec<f64>) {
    let mut names = Vec::new();
    let mut vals = Vec::new();
    for (i, (r, th)) in game.robots.iter().zip(thetas).enumerate() {
        for (p, v) in r.params.iter().zip(th) {
            if p.learnable {
                names.push(format!("robot{i}.{}", p.name));
                vals.push(*v);
            }
        }
    }
    (names, vals)
}

/// Root mean square of the per-parameter relative errors `(θ_k − θ*_k) / |θ*_k|` (mixed
/// scales: a terminal weight of 20 and a collision weight of 0.1 count alike).
fn rel_error(a: &[f64], truth: &[f64]) -> f64 {
    if truth.is_empty() {
        return 0.0;
    }
    let sum: f64 = a
        .iter()
        .zip(truth)
        .map(|(x, t)| ((x - t) / t.abs().max(1e-12)).powi(2))
        .sum();
    (sum / truth.len() as f64).sqrt()
}

fn one(spec: &str, args: &LossArgs) -> Result<ScenarioResult> {
    let sc = crate::load::load(spec)?.scenario;
    let l = &sc.learning;
    let spec = DemoSpec {
        count: l.demos,
        noise: l.noise,
        seed: l.seed,
        perturbation: l.perturbation,
    };
    let cold = ForwardSettings::for_solver(l.cold_solver);
    let demos = generate(&sc.game, &spec, &cold)?;
    let (names, truth) = learnable(&sc.game, &sc.game.thetas());
    let (_, init) = learnable(&sc.game, &sc.init);
    Ok(ScenarioResult {
        scenario: sc.name.clone(),
        robots: sc.game.robots.len(),
        horizon: sc.game.horizon,
        demonstrations: demos.len(),
        noise: l.noise,
        learnable: names,
        d3g: d3g_curve(&sc, &demos, &truth, args)?,
        ikkt: ikkt_outcome(&sc, &demos, &cold, &truth)?,
        truth,
        init,
    })
}

/// D3G (paper Algorithm 1) from the scenario's initial values: its loss and parameter
/// error per iteration.
fn d3g_curve(sc: &Scenario, demos: &[Demo], truth: &[f64], args: &LossArgs) -> Result<D3gResult> {
    let (name, l, game) = (sc.name.as_str(), &sc.learning, &sc.game);
    let forward = ForwardSettings::for_solver(l.solver);
    let settings = LearnSettings {
        forward: forward.clone(),
        backward: BackwardSettings::for_solver(args.backward),
        mode: l.grad,
        optimizer: l.optimizer,
        lr: l.lr,
        max_iters: args.iters.unwrap_or(l.iters),
        ..Default::default()
    };
    let mut learner = Learner::new(game, demos.to_vec(), settings.clone())?;
    // As `d3g learn`/`d3g run`: the first solves start from the demonstrations.
    let layout = game.layout();
    for (d, demo) in demos.iter().enumerate() {
        learner.warm_start(d, demo.warm_start(&layout));
    }
    let t = Instant::now();
    let res = learner.run(&sc.init, &mut |rec| {
        if rec.iter % 20 == 0 {
            eprintln!(
                "bench loss: {name}: D3G iteration {:>4}: loss {:.4e}",
                rec.iter, rec.total
            );
        }
        true
    })?;
    let seconds = t.elapsed().as_secs_f64();
    let loss: Vec<f64> = res.history.iter().map(|r| r.total).collect();
    let robot_losses: Vec<Vec<f64>> = (0..game.robots.len())
        .map(|i| res.history.iter().map(|r| r.losses[i]).collect())
        .collect();
    let param_error: Vec<f64> = res
        .history
        .iter()
        .map(|r| rel_error(&learnable(game, &r.params).1, truth))
        .collect();
    let (_, learned) = learnable(game, &res.params);
    Ok(D3gResult {
        mode: settings.mode.to_string(),
        optimizer: settings.optimizer.to_string(),
        lr: settings.lr,
        forward: forward.solver.name(),
        backward: args.backward.name(),
        iterations: res.history.len().saturating_sub(1),
        stop: format!("{:?}", res.stop),
        initial_loss: loss.first().copied().unwrap_or(f64::NAN),
        final_loss: loss.last().copied().unwrap_or(f64::NAN),
        final_param_error: param_error.last().copied().unwrap_or(f64::NAN),
        learned,
        seconds,
        loss,
        robot_losses,
        param_error,
    })
}

/// IKKT from the same initial values (they matter only for nonlinear parameters), its
/// learned θ's loss by cold forward solves.
fn ikkt_outcome(
    sc: &Scenario,
    demos: &[Demo],
    cold: &ForwardSettings,
    truth: &[f64],
) -> Result<IkktOutcome> {
    let mut start_game = sc.game.clone();
    start_game.set_thetas(&sc.init);
    let ik = ikkt(
        &start_game,
        demos,
        &IkktSettings {
            // Its θ's loss: forward solves from a cold start.
            loss: Some(cold.clone()),
            ..Default::default()
        },
    )?;
    let (_, learned) = learnable(&sc.game, &ik.params);
    Ok(IkktOutcome {
        status: ik.status.to_string(),
        iterations: ik.robots.iter().map(|r| r.iterations).max().unwrap_or(0),
        kkt_residual: ik.residual,
        loss: ik.loss.as_ref().map(|l| l.total),
        robot_losses: ik.loss.as_ref().map(|l| l.losses.clone()),
        param_error: rel_error(&learned, truth),
        learned,
        // Its own time, without the forward solves that evaluate its loss.
        seconds: ik.seconds,
    })
}

/// Runs `d3g bench loss`.
pub fn loss(args: &LossArgs) -> Result<()> {
    if args.scenarios.is_empty() {
        bail!("give at least one scenario");
    }
    ensure_dir(&args.out)?;
    let machine = Machine::describe();
    let known: Vec<&str> = d3g::scenario::builtins().iter().map(|(n, _)| *n).collect();
    let mut results = Vec::new();
    let mut skipped: Vec<(String, String)> = Vec::new();
    for name in &args.scenarios {
        if !known.contains(&name.as_str()) && !crate::load::is_path(name) {
            let why = format!(
                "not a built-in scenario (known: {}); skipped",
                known.join(", ")
            );
            eprintln!("bench loss: {name}: {why}");
            skipped.push((name.clone(), why));
            continue;
        }
        match one(name, args) {
            Ok(r) => {
                write_scenario(&args.out, &r)?;
                results.push(r);
            }
            Err(e) => {
                let why = format!("failed: {e:#}");
                eprintln!("bench loss: {name}: {why}");
                skipped.push((name.clone(), why));
            }
        }
    }
    write_json(
        &args.out.join("loss.json"),
        &Report {
            command: command_line(),
            machine: &machine,
            param_error: PARAM_ERROR,
            scenarios: &results,
            skipped: &skipped,
        },
    )?;
    println!("Learning loss, D3G against IKKT (paper Fig. 8); parameter error {PARAM_ERROR}.");
    println!("machine: {}", machine.summary());
    println!(
        "{:<18} {:>6} {:>10} {:>10} {:>9} {:>8} {:>10} | {:>10} {:>9} {:>8} {:>10}",
        "scenario",
        "iters",
        "D3G L0",
        "D3G L",
        "θ error",
        "time",
        "stop",
        "IKKT L",
        "θ error",
        "time",
        "status"
    );
    for r in &results {
        println!(
            "{:<18} {:>6} {:>10.3e} {:>10.3e} {:>9.2e} {:>7.1}s {:>10} | {:>10} {:>9.2e} {:>7.2}s {:>10}",
            r.scenario,
            r.d3g.iterations,
            r.d3g.initial_loss,
            r.d3g.final_loss,
            r.d3g.final_param_error,
            r.d3g.seconds,
            r.d3g.stop,
            r.ikkt.loss.map_or("-".into(), |v| format!("{v:.3e}")),
            r.ikkt.param_error,
            r.ikkt.seconds,
            r.ikkt.status
        );
    }
    for (n, why) in &skipped {
        println!("{n}: {why}");
    }
    println!(
        "wrote {} loss.json and loss-<scenario>.{{csv,png,svg}}",
        args.out.display()
    );
    Ok(())
}

fn write_scenario(dir: &Path, r: &ScenarioResult) -> Result<()> {
    let mut header = vec!["iteration".to_string(), "d3g_loss".to_string()];
    header.extend((0..r.robots).map(|i| format!("d3g_loss_robot{i}")));
    header.extend(["d3g_param_error", "ikkt_loss", "ikkt_param_error"].map(String::from));
    let rows: Vec<Vec<String>> = (0..r.d3g.loss.len())
        .map(|k| {
            let mut v = vec![k.to_string(), cell(r.d3g.loss[k])];
            v.extend(r.d3g.robot_losses.iter().map(|l| cell(l[k])));
            v.push(cell(r.d3g.param_error[k]));
            v.push(r.ikkt.loss.map(cell).unwrap_or_default());
            v.push(cell(r.ikkt.param_error));
            v
        })
        .collect();
    let h: Vec<&str> = header.iter().map(String::as_str).collect();
    write_csv(&dir.join(format!("loss-{}.csv", r.scenario)), &h, &rows)?;
    for ext in ["png", "svg"] {
        render(&dir.join(format!("loss-{}.{ext}", r.scenario)), r)?;
    }
    Ok(())
}

const FONT: &str = "sans-serif";
const SIZE: (u32, u32) = (1400, 620);
const COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];
const IKKT: RGBColor = RGBColor(214, 39, 40);

fn register_fonts() -> Result<()> {
    static ONCE: Once = Once::new();
    let mut result = Ok(());
    ONCE.call_once(|| {
        for (style, bytes) in [
            (FontStyle::Normal, dejavu::sans::regular()),
            (FontStyle::Bold, dejavu::sans::bold()),
        ] {
            if plotters::style::register_font(FONT, style, bytes).is_err() {
                result = Err(anyhow!("the bundled font could not be loaded"));
            }
        }
    });
    result
}

fn render(path: &Path, r: &ScenarioResult) -> Result<()> {
    register_fonts()?;
    let svg = path.extension().is_some_and(|e| e == "svg");
    if svg {
        let mut s = String::new();
        {
            let root = SVGBackend::with_string(&mut s, SIZE).into_drawing_area();
            draw(&root, r).map_err(|e| anyhow!("drawing {}: {e}", path.display()))?;
            root.present()
                .map_err(|e| anyhow!("drawing {}: {e}", path.display()))?;
        }
        write_atomic(path, s.as_bytes())
    } else {
        with_atomic_path(path, |tmp| {
            let root = BitMapBackend::new(tmp, SIZE).into_drawing_area();
            draw(&root, r).map_err(|e| anyhow!("drawing: {e}"))?;
            root.present()
                .map_err(|e| anyhow!("encoding the PNG: {e}"))?;
            Ok(())
        })
    }
}

type Res<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// A log range over the positive values, at most 14 decades deep (values below its floor
/// are at machine precision and drawn on the floor).
fn log_range(vals: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = vals
        .filter(|v| v.is_finite() && *v > 0.0)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if lo <= hi {
        ((lo / 2.0).max(hi * 1e-14), hi * 2.0)
    } else {
        (1e-6, 1.0)
    }
}

fn draw<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, r: &ScenarioResult) -> Res<DB> {
    root.fill(&WHITE)?;
    let root = root.titled(
        &format!(
            "Learning loss, D3G vs IKKT: {} ({} robots, {} demonstrations, noise {})",
            r.scenario, r.robots, r.demonstrations, r.noise
        ),
        (FONT, 24),
    )?;
    let (left, right) = root.split_horizontally(SIZE.0 as i32 * 56 / 100);
    draw_losses(&left, r)?;
    draw_param_errors(&right, r)
}

/// The last iteration (the x range of both panels).
fn last_iteration(r: &ScenarioResult) -> f64 {
    (r.d3g.loss.len().max(2) - 1) as f64
}

fn positive(v: f64) -> bool {
    v.is_finite() && v > 0.0
}

/// Left panel: D3G's total and per-robot losses per iteration, IKKT's total dashed.
fn draw_losses<DB: DrawingBackend>(left: &DrawingArea<DB, Shift>, r: &ScenarioResult) -> Res<DB> {
    let xmax = last_iteration(r);
    let mut all: Vec<f64> = r.d3g.loss.clone();
    all.extend(r.d3g.robot_losses.iter().flatten());
    all.extend(r.ikkt.loss);
    let (y0, y1) = log_range(all.into_iter());
    let mut chart = ChartBuilder::on(left)
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(80)
        .build_cartesian_2d(0.0..xmax, (y0..y1).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("learning iteration")
        .y_desc("loss L (sum over demonstrations)")
        .axis_desc_style((FONT, 17))
        .label_style((FONT, 14))
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_label_formatter(&|v| format!("{v:.0e}"))
        .light_line_style(RGBColor(238, 238, 238))
        .draw()?;
    for (i, l) in r.d3g.robot_losses.iter().enumerate() {
        let c = COLORS[i % COLORS.len()];
        chart
            .draw_series(LineSeries::new(
                l.iter()
                    .enumerate()
                    .filter(|(_, v)| positive(**v))
                    .map(|(k, v)| (k as f64, v.max(y0))),
                c.stroke_width(1),
            ))?
            .label(format!("D3G L_{i} (robot {i})"))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .draw_series(LineSeries::new(
            r.d3g
                .loss
                .iter()
                .enumerate()
                .filter(|(_, v)| positive(**v))
                .map(|(k, v)| (k as f64, v.max(y0))),
            BLACK.stroke_width(3),
        ))?
        .label("D3G total")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(3)));
    if let Some(v) = r.ikkt.loss.filter(|v| positive(*v)) {
        let v = v.max(y0);
        chart
            .draw_series(std::iter::once(DashedPathElement::new(
                vec![(0.0, v), (xmax, v)],
                10,
                6,
                IKKT.stroke_width(3),
            )))?
            .label(if v <= y0 * 1.0001 {
                "IKKT total (its θ, forward-solved; at the floor: ≈ 0)"
            } else {
                "IKKT total (its θ, forward-solved)"
            })
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], IKKT.stroke_width(3)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .label_font((FONT, 14))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(200, 200, 200))
        .draw()?;
    Ok(())
}

/// Right panel: both methods' parameter error.
fn draw_param_errors<DB: DrawingBackend>(
    right: &DrawingArea<DB, Shift>,
    r: &ScenarioResult,
) -> Res<DB> {
    let xmax = last_iteration(r);
    let mut errs = r.d3g.param_error.clone();
    errs.push(r.ikkt.param_error);
    let (e0, e1) = log_range(errs.into_iter());
    let mut chart = ChartBuilder::on(right)
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(80)
        .build_cartesian_2d(0.0..xmax, (e0..e1).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("learning iteration")
        .y_desc("parameter error (RMS of relative errors)")
        .axis_desc_style((FONT, 17))
        .label_style((FONT, 14))
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_label_formatter(&|v| format!("{v:.0e}"))
        .light_line_style(RGBColor(238, 238, 238))
        .draw()?;
    chart
        .draw_series(LineSeries::new(
            r.d3g
                .param_error
                .iter()
                .enumerate()
                .filter(|(_, v)| positive(**v))
                .map(|(k, v)| (k as f64, v.max(e0))),
            BLACK.stroke_width(3),
        ))?
        .label("D3G")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(3)));
    let v = r.ikkt.param_error;
    if positive(v) {
        let v = v.max(e0);
        chart
            .draw_series(std::iter::once(DashedPathElement::new(
                vec![(0.0, v), (xmax, v)],
                10,
                6,
                IKKT.stroke_width(3),
            )))?
            .label(format!(
                "IKKT ({} iterations, {:.2} s)",
                r.ikkt.iterations, r.ikkt.seconds
            ))
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], IKKT.stroke_width(3)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::MiddleRight)
        .label_font((FONT, 14))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(200, 200, 200))
        .draw()?;
    Ok(())
}
