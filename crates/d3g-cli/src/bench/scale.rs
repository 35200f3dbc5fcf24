//! `d3g bench scale` and `d3g bench large`: the scalability study of issue 5 (D3G as in the
//! paper, D3G with the fast solvers, GT-IRL dense and sparse, IKKT) on the grid game, one
//! learning iteration per method against the number of robots.

use super::alloc;
use super::{
    at_least_one, command_line, human_time, load_average, model_arg, peak_rss_mib, positive,
    robots_arg, write_rows, Machine,
};
use crate::io::{ensure_dir, write_json};
use crate::plot::{plot_loglog, LogLogChart};
use anyhow::{bail, Context, Result};
use clap::Args;
use d3g::graph::GraphKind;
use d3g_bench::graph_name;
use d3g_bench::scale::{
    measure, skip_reason, Case, Method, ScaleCsvRow, ScaleRow, ScaleSettings, StudyRow,
};
use d3g_bench::sweep::{sizes, Outcome, Sweep, SweepJob};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

fn method_arg(s: &str) -> Result<Method, String> {
    s.parse()
}

fn nonnegative_usize(s: &str) -> Result<usize, String> {
    s.parse::<usize>().map_err(|e| e.to_string())
}

/// Options of `d3g bench scale`.
#[derive(Debug, Args)]
pub struct ScaleArgs {
    /// Robot counts, comma-separated (k-nearest-neighbour graph, k = 4).
    #[arg(long, value_delimiter = ',', value_parser = robots_arg,
          default_value = "3,6,12,24,48,96")]
    pub robots: Vec<usize>,
    /// Also run the complete graph at the robot counts up to this one (0: never).
    #[arg(long, value_parser = nonnegative_usize, default_value_t = 12)]
    pub complete_max_robots: usize,
    #[command(flatten)]
    pub common: CommonArgs,
}

/// Options of `d3g bench large`.
#[derive(Debug, Args)]
pub struct LargeArgs {
    /// Robot counts, comma-separated (k-nearest-neighbour graph, k = 4).
    #[arg(long, value_delimiter = ',', value_parser = robots_arg, default_value = "1024")]
    pub robots: Vec<usize>,
    /// Methods, comma-separated.
    #[arg(long, value_delimiter = ',', value_parser = method_arg, default_value = "d3g-fast,ikkt")]
    pub methods: Vec<Method>,
    /// Robot model (a built-in model name).
    #[arg(long, value_parser = model_arg, default_value = "unicycle")]
    pub model: String,
    /// Horizon T (steps of 0.1 s).
    #[arg(long, value_parser = at_least_one, default_value_t = 50)]
    pub horizon: usize,
    /// Timed learning iterations per configuration.
    #[arg(long, value_parser = at_least_one, default_value_t = 1)]
    pub repeats: usize,
    /// Make one untimed learning iteration first (by default none: at this size it costs
    /// as much as the timed one, and the fast solvers' one-time setup is small).
    #[arg(long)]
    pub warm_up: bool,
    /// Output directory.
    #[arg(long, value_name = "DIR", default_value = "bench")]
    pub out: PathBuf,
}

/// Options shared by the study's commands.
#[derive(Debug, Args)]
pub struct CommonArgs {
    /// Methods, comma-separated.
    #[arg(long, value_delimiter = ',', value_parser = method_arg,
          default_value = "d3g-paper,d3g-fast,d3g-newton,gt-irl-dense,gt-irl-sparse,ikkt")]
    pub methods: Vec<Method>,
    /// Robot model (a built-in model name).
    #[arg(long, value_parser = model_arg, default_value = "unicycle")]
    pub model: String,
    /// Horizon T (steps of 0.1 s).
    #[arg(long, value_parser = at_least_one, default_value_t = 50)]
    pub horizon: usize,
    /// Timed learning iterations per configuration (the median is reported).
    #[arg(long, value_parser = at_least_one, default_value_t = 3)]
    pub repeats: usize,
    /// Time budget (s): repeats stop once their total exceeds it, and a method whose one
    /// iteration took longer than this at one size is not run at larger sizes.
    #[arg(long, value_parser = positive, default_value_t = 30.0)]
    pub budget: f64,
    /// Iteration cap of gradient-play and of GT-IRL's central gradient descent.
    #[arg(long, value_parser = at_least_one, default_value_t = 500)]
    pub gradient_iters: usize,
    /// Round cap of network-flow (it needs far more than is practical: 20 000 rounds
    /// still leave a relative residual of 0.04 at 3 robots; see docs/performance.md).
    #[arg(long, value_parser = at_least_one, default_value_t = 50)]
    pub network_flow_rounds: usize,
    /// Skip network-flow when its Z_i copies would need more than this (GiB).
    #[arg(long, value_parser = positive, default_value_t = 2.0)]
    pub network_flow_memory_gib: f64,
    /// Skip the dense GT-IRL backward when the dense A would need more than this (GiB).
    #[arg(long, value_parser = positive, default_value_t = 2.0)]
    pub dense_memory_gib: f64,
    /// Output directory.
    #[arg(long, value_name = "DIR", default_value = "bench")]
    pub out: PathBuf,
}

/// What setting up one size cost (untimed in the rows).
#[derive(Debug, Clone, Serialize)]
struct CaseInfo {
    graph: String,
    robots: usize,
    unknowns: usize,
    edges: usize,
    max_degree: usize,
    demo_seconds: f64,
    equilibrium_rounds: usize,
    network_flow_local_gib: f64,
    network_flow_full_gib: f64,
    dense_a_gib: f64,
}

impl CaseInfo {
    fn of(case: &Case) -> Self {
        let gib = |b: f64| b / (1u64 << 30) as f64;
        CaseInfo {
            graph: case.graph.clone(),
            robots: case.robots(),
            unknowns: case.game.layout().total,
            edges: case.game.graph.edge_count(),
            max_degree: case.max_degree(),
            demo_seconds: case.demo_seconds,
            equilibrium_rounds: case.warm_rounds,
            network_flow_local_gib: gib(case.network_flow_bytes(case.learnable())),
            network_flow_full_gib: gib(case.network_flow_bytes(1)),
            dense_a_gib: gib(case.dense_bytes()),
        }
    }
}

/// `scale.json` / `large.json`.
#[derive(Serialize)]
struct Report<'a> {
    command: String,
    machine: &'a Machine,
    game: String,
    model: &'a str,
    horizon: usize,
    warm_start: &'static str,
    settings: &'a ScaleSettings,
    methods: Vec<(&'static str, &'static str)>,
    cases: &'a [CaseInfo],
    rows: &'a [StudyRow],
    total_seconds: f64,
    load_average_at_end: Option<[f64; 3]>,
    peak_rss_mib: Option<f64>,
}

const WARM: &str = "every method starts from the equilibrium at the true parameters (one \
    cold best-response solve, untimed; the demonstration is that equilibrium plus noise \
    sigma = 0.01); each timed iteration \
    moves the parameters by 0.1-0.3 % and warm-starts its forward solve from the previous \
    iterate";

fn settings_of(c: &CommonArgs) -> ScaleSettings {
    ScaleSettings {
        repeats: c.repeats,
        budget: c.budget,
        gradient_iters: c.gradient_iters,
        network_flow_rounds: c.network_flow_rounds,
        network_flow_memory_limit: c.network_flow_memory_gib * (1u64 << 30) as f64,
        dense_memory_limit: c.dense_memory_gib * (1u64 << 30) as f64,
        ..Default::default()
    }
}

/// The study on one graph: per size a [`Case`] (its setup recorded in `infos`), then
/// each method, with its heap peak and a progress line.
struct Study<'a> {
    kind: GraphKind,
    model: &'a str,
    horizon: usize,
    s: &'a ScaleSettings,
    tag: &'a str,
    infos: Vec<CaseInfo>,
}

impl SweepJob for Study<'_> {
    type Key = Method;
    type Setup = Case;
    type Row = StudyRow;
    type Error = anyhow::Error;

    fn setup(&mut self, m: usize) -> Result<Case> {
        let (kind, tag) = (&self.kind, self.tag);
        let t = Instant::now();
        let case = Case::new(self.model, m, self.horizon, kind)
            .with_context(|| format!("setting up {m} robots ({kind:?})"))?;
        self.infos.push(CaseInfo::of(&case));
        eprintln!(
            "bench {tag}: {} {m} robots: setup {:.1} s (equilibrium: {} best-response rounds)",
            case.graph,
            t.elapsed().as_secs_f64(),
            case.warm_rounds
        );
        Ok(case)
    }

    fn run(&mut self, case: &Case, &method: &Method, m: usize) -> Result<StudyRow> {
        let base = alloc::reset_peak();
        let r = measure(method, case, self.s)
            .with_context(|| format!("{method} at {m} robots ({})", case.graph))?;
        let peak = (alloc::peak().saturating_sub(base)) as f64 / (1u64 << 20) as f64;
        eprintln!(
            "bench {}: {method:>13}, {m:>4} robots: {} (forward {}, backward {}, {}/{}), peak {:.0} MiB",
            self.tag,
            human_time(r.total.median),
            human_time(r.forward_median.unwrap_or(f64::NAN)),
            human_time(r.backward_median.unwrap_or(f64::NAN)),
            r.forward_status,
            r.backward_status,
            peak
        );
        Ok(StudyRow {
            method: method.name().into(),
            graph: case.graph.clone(),
            robots: m,
            peak_mib: Some(peak),
            skipped: None,
            measured: Some(r),
        })
    }

    fn seconds(row: &StudyRow) -> f64 {
        row.measured.as_ref().map_or(0.0, |x| x.total.min)
    }

    fn skip(
        &self,
        case: &Case,
        &method: &Method,
        _: usize,
        over: Option<String>,
    ) -> Option<String> {
        let reasons: Vec<String> = over
            .into_iter()
            .chain(skip_reason(method, case, self.s))
            .collect();
        (!reasons.is_empty()).then(|| reasons.join("; and "))
    }

    fn skipped(&mut self, method: &Method, m: usize, reason: &str) {
        eprintln!(
            "bench {}: {method:>13}, {m:>4} robots: skipped ({reason})",
            self.tag
        );
    }
}

/// Runs the study on each `(graph, robot counts)` in turn; returns rows and case infos.
fn study(
    graphs: &[(GraphKind, &[usize])],
    methods: &[Method],
    model: &str,
    horizon: usize,
    s: &ScaleSettings,
    tag: &str,
) -> Result<(Vec<StudyRow>, Vec<CaseInfo>)> {
    let sweep = Sweep {
        budget: s.budget,
        what: "iteration",
    };
    let mut rows = Vec::new();
    let mut infos = Vec::new();
    for (kind, robots) in graphs {
        let mut job = Study {
            kind: kind.clone(),
            model,
            horizon,
            s,
            tag,
            infos: Vec::new(),
        };
        let graph = graph_name(kind);
        for e in sweep.run(&mut job, robots, methods)? {
            rows.push(match e.outcome {
                Outcome::Ran(row) => row,
                Outcome::Skipped(reason) => StudyRow {
                    method: e.key.name().into(),
                    graph: graph.clone(),
                    robots: e.robots,
                    peak_mib: None,
                    skipped: Some(reason),
                    measured: None,
                },
            });
        }
        infos.extend(job.infos);
    }
    Ok((rows, infos))
}

fn find<'a>(rows: &'a [StudyRow], method: Method, graph: &str, m: usize) -> Option<&'a StudyRow> {
    rows.iter()
        .find(|r| r.method == method.name() && r.graph == graph && r.robots == m)
}

fn short_skip(reason: &str) -> String {
    let mut parts = Vec::new();
    if reason.starts_with("over budget") {
        parts.push("over budget");
    }
    if reason.contains("network-flow's Z_i") {
        parts.push("OOM est. (Z_i)");
    } else if reason.contains("dense A") {
        parts.push("OOM est. (dense)");
    }
    if parts.is_empty() {
        "skipped".into()
    } else {
        parts.join(", ")
    }
}

fn print_tables(rows: &[StudyRow], methods: &[Method], graph: &str, robots: &[usize]) {
    let ok = |m: Method, n: usize| find(rows, m, graph, n);
    let mut header = format!("{:<14}", "method");
    for &n in robots {
        header.push_str(&format!(" {:>16}", format!("{n} robots")));
    }
    println!("time per learning iteration (median; ikkt: time to its solution), graph {graph}:");
    println!("{header}");
    for &me in methods {
        let mut line = format!("{:<14}", me.name());
        for &n in robots {
            let c = match ok(me, n) {
                Some(StudyRow {
                    measured: Some(x), ..
                }) => {
                    let capped =
                        !x.forward_status.is_converged() || !x.backward_status.is_converged();
                    format!(
                        "{}{}",
                        human_time(x.total.median),
                        if capped { "*" } else { "" }
                    )
                }
                Some(StudyRow {
                    skipped: Some(s), ..
                }) => short_skip(s),
                _ => "-".into(),
            };
            line.push_str(&format!(" {c:>16}"));
        }
        println!("{line}");
    }
    println!("(* a solver stopped at its cap: gradient-play/central gradient iterations or network-flow rounds)");
    println!();
    println!(
        "{:<14} {:>6} {:>10} {:>10} {:>10} {:>10} {:>10} {:>11} {:>11} {:>9} {:>8}",
        "method",
        "robots",
        "total",
        "spread",
        "forward",
        "backward",
        "robot max",
        "robot mean",
        "msgs/robot",
        "KB/robot",
        "peak MiB"
    );
    for &me in methods {
        for &n in robots {
            if let Some(StudyRow {
                measured: Some(x),
                peak_mib,
                ..
            }) = ok(me, n)
            {
                println!(
                    "{:<14} {:>6} {:>10} {:>10} {:>10} {:>10} {:>10} {:>11} {:>11} {:>9} {:>8.0}",
                    me.name(),
                    n,
                    human_time(x.total.median),
                    format!(
                        "±{:.0}%",
                        50.0 * (x.total.max - x.total.min) / x.total.median
                    ),
                    human_time(x.forward_median.unwrap_or(f64::NAN)),
                    human_time(x.backward_median.unwrap_or(f64::NAN)),
                    human_time(x.robot_max.unwrap_or(f64::NAN)),
                    human_time(x.robot_mean.unwrap_or(f64::NAN)),
                    x.messages_per_robot
                        .map_or("-".into(), |v| format!("{v:.0}")),
                    x.bytes_per_robot
                        .map_or("-".into(), |v| format!("{:.0}", v / 1024.0)),
                    peak_mib.unwrap_or(f64::NAN)
                );
            }
        }
    }
    for &me in methods {
        for &n in robots {
            if let Some(StudyRow {
                skipped: Some(s), ..
            }) = ok(me, n)
            {
                println!("{} at {n} robots: {s}", me.name());
            }
        }
    }
}

fn plot(
    path: &Path,
    rows: &[StudyRow],
    methods: &[Method],
    graph: &str,
    title: &str,
    y_desc: &str,
    value: impl Fn(&ScaleRow) -> Option<f64>,
) -> Result<()> {
    let series: Vec<(String, Vec<(f64, f64)>)> = methods
        .iter()
        .filter_map(|&me| {
            let mine: Vec<&ScaleRow> = rows
                .iter()
                .filter(|r| r.method == me.name() && r.graph == graph)
                .filter_map(|r| r.measured.as_ref())
                .collect();
            let pts: Vec<(f64, f64)> = mine
                .iter()
                .filter_map(|x| value(x).map(|v| (x.robots as f64, v)))
                .collect();
            if pts.is_empty() {
                return None;
            }
            let mut label = me.name().to_string();
            if mine
                .iter()
                .any(|x| !x.forward_status.is_converged() || !x.backward_status.is_converged())
            {
                label.push_str(" (capped)");
            }
            Some((label, pts))
        })
        .collect();
    plot_loglog(
        path,
        &LogLogChart {
            title,
            x_desc: "robots",
            y_desc,
            series: &series,
            reference: None,
        },
    )
}

const GAME: &str = "grid_game: unicycles on a grid driving 3 m forward in formation with \
    collision avoidance; learnable goal and formation weights (2 per robot)";

/// What `scale.json` / `large.json` hold besides the rows.
struct Run<'a> {
    machine: &'a Machine,
    model: &'a str,
    horizon: usize,
    settings: &'a ScaleSettings,
    methods: &'a [Method],
    total_seconds: f64,
}

/// Writes `stem.csv` and `stem.json` into `dir`.
fn write_files(
    dir: &Path,
    stem: &str,
    run: &Run,
    rows: &[StudyRow],
    infos: &[CaseInfo],
) -> Result<()> {
    let csv: Vec<ScaleCsvRow> = rows.iter().map(ScaleCsvRow::from).collect();
    write_rows(&dir.join(format!("{stem}.csv")), &csv)?;
    let report = Report {
        command: command_line(),
        machine: run.machine,
        game: GAME.into(),
        model: run.model,
        horizon: run.horizon,
        warm_start: WARM,
        settings: run.settings,
        methods: run
            .methods
            .iter()
            .map(|m| (m.name(), m.description()))
            .collect(),
        cases: infos,
        rows,
        total_seconds: run.total_seconds,
        load_average_at_end: load_average(),
        peak_rss_mib: peak_rss_mib(),
    };
    write_json(&dir.join(format!("{stem}.json")), &report)
}

/// Runs `d3g bench scale`.
pub fn scale(args: &ScaleArgs) -> Result<()> {
    let c = &args.common;
    if c.methods.is_empty() || args.robots.is_empty() {
        bail!("nothing to benchmark: give at least one method and one robot count");
    }
    ensure_dir(&c.out)?;
    let machine = Machine::describe();
    let start = Instant::now();
    let s = settings_of(c);
    let robots = sizes(&args.robots);
    let complete: Vec<usize> = robots
        .iter()
        .copied()
        .filter(|&m| m <= args.complete_max_robots)
        .collect();
    let graphs = [
        (GraphKind::Knn(4), robots.as_slice()),
        (GraphKind::Complete, complete.as_slice()),
    ];
    let (rows, infos) = study(&graphs, &c.methods, &c.model, c.horizon, &s, "scale")?;
    let run = Run {
        machine: &machine,
        model: &c.model,
        horizon: c.horizon,
        settings: &s,
        methods: &c.methods,
        total_seconds: start.elapsed().as_secs_f64(),
    };
    write_files(&c.out, "scale", &run, &rows, &infos)?;
    plot_scale(c, &rows, !complete.is_empty())?;
    println!(
        "Scalability: {} grid game, T = {}, one demonstration; {WARM}.",
        c.model, c.horizon
    );
    println!("machine: {}", machine.summary());
    for m in &c.methods {
        println!("  {:<14} {}", m.name(), m.description());
    }
    println!();
    print_tables(&rows, &c.methods, "knn4", &robots);
    if !complete.is_empty() {
        println!();
        print_tables(&rows, &c.methods, "complete", &complete);
    }
    let mut files = vec![
        "scale.csv",
        "scale.json",
        "scale.png",
        "scale.svg",
        "scale-robot.png",
        "scale-robot.svg",
    ];
    if !complete.is_empty() {
        files.extend(["scale-complete.png", "scale-complete.svg"]);
    }
    println!(
        "wrote {} in {} (total {:.0} s)",
        files.join(", "),
        c.out.display(),
        run.total_seconds
    );
    Ok(())
}

/// `scale.png`, `scale-robot.png` and (with the complete graph) `scale-complete.png`,
/// each also as `.svg`.
fn plot_scale(c: &CommonArgs, rows: &[StudyRow], complete: bool) -> Result<()> {
    for ext in ["png", "svg"] {
        plot(
            &c.out.join(format!("scale.{ext}")),
            rows,
            &c.methods,
            "knn4",
            &format!(
                "One learning iteration, {} grid game, k-NN graph (k = 4), T = {}",
                c.model, c.horizon
            ),
            "median time per iteration (s)",
            |x| Some(x.total.median),
        )?;
        plot(
            &c.out.join(format!("scale-robot.{ext}")),
            rows,
            &c.methods,
            "knn4",
            &format!(
                "Per-robot compute per iteration (slowest robot), k-NN graph (k = 4), T = {}",
                c.horizon
            ),
            "time inside one robot's steps (s)",
            |x| x.robot_max,
        )?;
        if complete {
            plot(
                &c.out.join(format!("scale-complete.{ext}")),
                rows,
                &c.methods,
                "complete",
                &format!(
                    "One learning iteration, {} grid game, complete graph, T = {}",
                    c.model, c.horizon
                ),
                "median time per iteration (s)",
                |x| Some(x.total.median),
            )?;
        }
    }
    Ok(())
}

/// Runs `d3g bench large`.
pub fn large(args: &LargeArgs) -> Result<()> {
    if args.methods.is_empty() || args.robots.is_empty() {
        bail!("nothing to benchmark: give at least one method and one robot count");
    }
    ensure_dir(&args.out)?;
    let machine = Machine::describe();
    let start = Instant::now();
    let s = ScaleSettings {
        repeats: args.repeats,
        budget: f64::INFINITY,
        warm_up: args.warm_up,
        ..Default::default()
    };
    let robots = sizes(&args.robots);
    let graphs = [(GraphKind::Knn(4), robots.as_slice())];
    let (rows, infos) = study(
        &graphs,
        &args.methods,
        &args.model,
        args.horizon,
        &s,
        "large",
    )?;
    let run = Run {
        machine: &machine,
        model: &args.model,
        horizon: args.horizon,
        settings: &s,
        methods: &args.methods,
        total_seconds: start.elapsed().as_secs_f64(),
    };
    write_files(&args.out, "large", &run, &rows, &infos)?;
    println!(
        "Large scale: {} grid game, T = {}, k-NN graph (k = 4); {WARM}.",
        args.model, args.horizon
    );
    println!("machine: {}", machine.summary());
    print_tables(&rows, &args.methods, "knn4", &robots);
    for i in &infos {
        println!(
            "{} robots: {} unknowns, {} edges (max degree {}); setup (untimed): equilibrium and \
             demonstration {:.1} s ({} best-response rounds); network-flow would need {:.1} GiB \
             (local) / {:.2} GiB (full) for its Z_i copies, a dense A {:.0} GiB",
            i.robots,
            i.unknowns,
            i.edges,
            i.max_degree,
            i.demo_seconds,
            i.equilibrium_rounds,
            i.network_flow_local_gib,
            i.network_flow_full_gib,
            i.dense_a_gib
        );
    }
    println!(
        "wrote large.csv, large.json in {} (total {:.0} s)",
        args.out.display(),
        run.total_seconds
    );
    Ok(())
}
