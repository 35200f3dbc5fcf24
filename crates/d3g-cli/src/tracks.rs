//! `d3g tracks learn` and `d3g tracks predict`: real pedestrian tracks (ETH/UCY format) as
//! dynamic games with shared, learned cost parameters; predictions scored against the
//! constant-velocity baseline. The model file (learned.toml) holds the shared parameters
//! and the settings that turn windows into games.

use crate::io::{write_csv, write_json};
use crate::outdir::{input, OutputDir};
use crate::plot::{self, LineKind, Scene, Track};
use anyhow::{anyhow, bail, Context, Result};
use clap::{Args, Subcommand};
use d3g::forward::ForwardSettings;
use d3g::tracks::{
    constant_velocity, learn::TrackIteration, learn_shared, predict_window, window::subsample,
    windows, Displacement, PedestrianSettings, SharedParams, TrackLearnSettings, Window,
    WindowSpec, SHARED_NAMES,
};
use d3g_formats::tracks::read_tracks;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// `d3g tracks ...`.
#[derive(Args)]
pub struct TracksArgs {
    #[command(subcommand)]
    command: TracksCommand,
}

#[derive(Subcommand)]
enum TracksCommand {
    /// Learn the shared pedestrian cost parameters from track files (windows of 8 observed +
    /// 12 future steps); write learned.toml, learn.json and history.csv.
    Learn(LearnArgs),
    /// Predict every window of a track file with a learned model; write predictions.csv,
    /// metrics.json (ADE/FDE of the game and of constant velocity) and windows.png.
    Predict(PredictArgs),
}

/// `d3g tracks learn`.
#[derive(Args)]
struct LearnArgs {
    /// Track files (`frame person x y` per line, 0.4 s between annotated frames).
    #[arg(required = true)]
    files: Vec<PathBuf>,
    /// Output folder; d3g replaces only its own files there (not inputs, not others).
    #[arg(short, long)]
    out: PathBuf,
    /// Write into an output folder that holds files d3g did not write (they are never
    /// removed or replaced).
    #[arg(long, help = crate::outdir::FORCE_HELP)]
    force: bool,
    /// Training windows per file, evenly spaced over the scene (windows one frame apart
    /// overlap in 19 of their 20 frames).
    #[arg(long, default_value_t = 30)]
    max_windows: usize,
    /// About this many people per file (fewer windows from crowded scenes), so that every
    /// training scene weighs about the same in the shared loss.
    #[arg(long, default_value_t = 150)]
    max_people: usize,
    /// Adam iterations (on the logarithm of each parameter).
    #[arg(long, default_value_t = 40)]
    iterations: usize,
    /// Adam step.
    #[arg(long, default_value_t = 0.15)]
    lr: f64,
    /// Observed steps averaged for each person's preferred velocity.
    #[arg(long, default_value_t = 4)]
    intent_steps: usize,
    /// Neighbours: closest approach of the constant-velocity extrapolations below this (m).
    #[arg(long, default_value_t = 2.0)]
    neighbour_radius: f64,
    /// At most this many neighbours per person.
    #[arg(long, default_value_t = 4)]
    max_neighbours: usize,
}

/// `d3g tracks predict`.
#[derive(Args)]
struct PredictArgs {
    /// The track file to predict.
    file: PathBuf,
    /// The model: learned.toml written by `d3g tracks learn`.
    #[arg(long)]
    model: PathBuf,
    /// Output folder; d3g replaces only its own files there (not inputs, not others).
    #[arg(short, long)]
    out: PathBuf,
    /// Write into an output folder that holds files d3g did not write (they are never
    /// removed or replaced).
    #[arg(long, help = crate::outdir::FORCE_HELP)]
    force: bool,
    /// Windows drawn in windows.png.
    #[arg(long, default_value_t = 4)]
    figure_windows: usize,
}

/// learned.toml.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelFile {
    /// Always `d3g-tracks`.
    format: String,
    /// Observed and predicted steps.
    observed: usize,
    /// Predicted steps.
    predicted: usize,
    /// Seconds between annotated frames.
    dt: f64,
    /// Observed steps averaged for the preferred velocity.
    intent_steps: usize,
    /// Neighbour radius (m).
    neighbour_radius: f64,
    /// Neighbours per person.
    max_neighbours: usize,
    /// The shared parameters by name.
    params: BTreeMap<String, f64>,
}

const FORMAT: &str = "d3g-tracks";

pub fn run(args: &TracksArgs) -> Result<()> {
    match &args.command {
        TracksCommand::Learn(a) => learn(a),
        TracksCommand::Predict(a) => predict(a),
    }
}

fn load_windows(file: &Path, spec: WindowSpec) -> Result<Vec<Window>> {
    let tracks = read_tracks(file)?;
    Ok(windows(&tracks, spec))
}

fn pedestrian_settings(
    dt: f64,
    intent: usize,
    radius: f64,
    k: usize,
) -> Result<PedestrianSettings> {
    if !(radius.is_finite() && radius > 0.0) {
        bail!("neighbour radius must be a positive number of metres, got {radius}");
    }
    if intent == 0 {
        bail!("intent steps must be at least 1");
    }
    if !(dt.is_finite() && dt > 0.0) {
        bail!("dt must be a positive number of seconds, got {dt}");
    }
    Ok(PedestrianSettings {
        dt,
        intent_steps: intent,
        neighbour_radius: radius,
        max_neighbours: k,
    })
}

#[derive(Serialize)]
struct FileRecord {
    file: String,
    windows: usize,
    used: usize,
}

#[derive(Serialize)]
struct HistoryRecord {
    iteration: usize,
    loss: f64,
    failed: usize,
    values: BTreeMap<String, f64>,
    gradient: BTreeMap<String, f64>,
}

fn named(v: &[f64; 5]) -> BTreeMap<String, f64> {
    SHARED_NAMES
        .iter()
        .zip(v)
        .map(|(n, &x)| (n.to_string(), x))
        .collect()
}

fn learn(a: &LearnArgs) -> Result<()> {
    let spec = WindowSpec::default();
    let pedestrians =
        pedestrian_settings(0.4, a.intent_steps, a.neighbour_radius, a.max_neighbours)?;
    if !(a.lr.is_finite() && a.lr > 0.0) {
        bail!("--lr must be positive, got {}", a.lr);
    }
    let inputs: Vec<_> = a.files.iter().map(|f| input(f, "track file")).collect();
    let out = OutputDir::begin(&a.out, &inputs, a.force)?;
    let mut train = Vec::new();
    let mut files = Vec::new();
    for f in &a.files {
        let all = load_windows(f, spec)?;
        let used = subsample(&all, a.max_windows, a.max_people);
        eprintln!(
            "{}: {} windows, {} used for training",
            f.display(),
            all.len(),
            used.len()
        );
        files.push(FileRecord {
            file: f.display().to_string(),
            windows: all.len(),
            used: used.len(),
        });
        train.extend(used);
    }
    if train.is_empty() {
        bail!("no training windows: the files have no run of 20 consecutive annotated frames with a person in all of them");
    }
    let settings = TrackLearnSettings {
        iterations: a.iterations,
        lr: a.lr,
        pedestrians,
        forward: ForwardSettings::default(),
    };
    let init = SharedParams::default();
    let t0 = Instant::now();
    let mut observer = |r: &TrackIteration| {
        eprintln!(
            "iteration {:3}  loss {:.5}  failed {}  values {}",
            r.iteration,
            r.loss,
            r.failed,
            r.values.map(|v| format!("{v:.4}")).join(" ")
        );
        !crate::outdir::interrupted()
    };
    let result = learn_shared(&train, &init, &settings, &mut observer)?;
    let seconds = t0.elapsed().as_secs_f64();
    let model = ModelFile {
        format: FORMAT.into(),
        observed: spec.observed,
        predicted: spec.predicted,
        dt: pedestrians.dt,
        intent_steps: pedestrians.intent_steps,
        neighbour_radius: pedestrians.neighbour_radius,
        max_neighbours: pedestrians.max_neighbours,
        params: named(&result.params.current()),
    };
    let text =
        format!(
        "# d3g tracks learn: shared pedestrian cost parameters, learned on {} windows of {}\n{}",
        result.windows,
        a.files.iter().map(|f| f.display().to_string()).collect::<Vec<_>>().join(", "),
        toml::to_string(&model).context("cannot encode learned.toml")?
    );
    crate::io::write_atomic(&out.path().join("learned.toml"), text.as_bytes())?;
    let history: Vec<HistoryRecord> = result
        .history
        .iter()
        .map(|r| HistoryRecord {
            iteration: r.iteration,
            loss: r.loss,
            failed: r.failed,
            values: named(&r.values),
            gradient: named(&r.gradient),
        })
        .collect();
    write_json(
        &out.path().join("learn.json"),
        &serde_json::json!({
            "files": files,
            "windows": result.windows,
            "groups": result.groups,
            "people": result.people,
            "largest_group": result.largest_group,
            "seconds": seconds,
            "init": named(&init.current()),
            "learned": named(&result.params.current()),
            "history": history,
        }),
    )?;
    let mut header = vec!["iteration".to_string(), "loss".into(), "failed".into()];
    header.extend(SHARED_NAMES.iter().map(|n| n.to_string()));
    let rows: Vec<Vec<String>> = result
        .history
        .iter()
        .map(|r| {
            let mut row = vec![
                r.iteration.to_string(),
                r.loss.to_string(),
                r.failed.to_string(),
            ];
            row.extend(r.values.iter().map(|v| v.to_string()));
            row
        })
        .collect();
    write_csv(&out.path().join("history.csv"), &header, &rows)?;
    out.commit()?;
    println!(
        "learned on {} windows ({} people, {} games) in {seconds:.1} s; {}",
        result.windows,
        result.people,
        result.groups,
        named(&result.params.current())
            .iter()
            .map(|(k, v)| format!("{k} = {v:.4}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!("wrote {}", a.out.join("learned.toml").display());
    Ok(())
}

fn read_model(path: &Path) -> Result<(WindowSpec, PedestrianSettings, SharedParams)> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read model file `{}`", path.display()))?;
    let m: ModelFile =
        toml::from_str(&text).map_err(|e| anyhow!("{}: {}", path.display(), e.message()))?;
    if m.format != FORMAT {
        bail!(
            "{}: format = `{}`, expected `{FORMAT}` (a file written by `d3g tracks learn`)",
            path.display(),
            m.format
        );
    }
    if m.observed < 2 || m.predicted == 0 {
        bail!(
            "{}: observed must be at least 2 and predicted at least 1",
            path.display()
        );
    }
    let ped = pedestrian_settings(m.dt, m.intent_steps, m.neighbour_radius, m.max_neighbours)
        .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    let mut params = SharedParams::default();
    for (k, name) in SHARED_NAMES.iter().enumerate() {
        let v = *m
            .params
            .get(*name)
            .ok_or_else(|| anyhow!("{}: params.\"{name}\" is missing", path.display()))?;
        let s = &mut params.values[k];
        // The file's values are the model; the bounds only guard learning.
        s.lower = s.lower.min(v);
        s.upper = s.upper.max(v);
        s.value = v;
    }
    if let Some(extra) = m
        .params
        .keys()
        .find(|k| !SHARED_NAMES.contains(&k.as_str()))
    {
        bail!(
            "{}: unknown parameter params.\"{extra}\"; expected {}",
            path.display(),
            SHARED_NAMES.join(", ")
        );
    }
    params
        .validate()
        .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    let spec = WindowSpec {
        observed: m.observed,
        predicted: m.predicted,
    };
    Ok((spec, ped, params))
}

fn predict(a: &PredictArgs) -> Result<()> {
    let (spec, ped, params) = read_model(&a.model)?;
    let all = load_windows(&a.file, spec)?;
    if all.is_empty() {
        bail!(
            "{}: no window (a run of {} consecutive annotated frames with a person in all of them)",
            a.file.display(),
            spec.observed + spec.predicted
        );
    }
    let inputs = [input(&a.file, "track file"), input(&a.model, "model file")];
    let out = OutputDir::begin(&a.out, &inputs, a.force)?;
    let forward = ForwardSettings::default();
    let t0 = Instant::now();
    let (mut game, mut cv) = (Displacement::default(), Displacement::default());
    let (mut groups, mut fallback) = (0, 0);
    let mut rows = Vec::new();
    let mut predictions = Vec::with_capacity(all.len());
    for (k, w) in all.iter().enumerate() {
        let p = predict_window(w, &params, &ped, &forward)?;
        let c = constant_velocity(w);
        game.add(&p.positions, &w.future);
        cv.add(&c, &w.future);
        groups += p.groups;
        fallback += p.fallback;
        rows.extend(prediction_rows(k, w, &p.positions, &c));
        predictions.push(p.positions);
    }
    let seconds = t0.elapsed().as_secs_f64();
    write_csv(
        &out.path().join("predictions.csv"),
        &[
            "window",
            "start_frame",
            "person",
            "step",
            "x",
            "y",
            "true_x",
            "true_y",
            "cv_x",
            "cv_y",
        ],
        &rows,
    )?;
    let metrics = serde_json::json!({
        "file": a.file.display().to_string(),
        "model": a.model.display().to_string(),
        "ade": game.ade(),
        "fde": game.fde(),
        "windows": all.len(),
        "people": game.people,
        "constant_velocity": { "ade": cv.ade(), "fde": cv.fde() },
        "groups": groups,
        "fallback_people": fallback,
        "seconds": seconds,
        "params": named(&params.current()),
    });
    write_json(&out.path().join("metrics.json"), &metrics)?;
    draw_windows(
        &out.path().join("windows.png"),
        &a.file,
        &all,
        &predictions,
        a.figure_windows,
    )?;
    out.commit()?;
    println!(
        "{}: {} windows, {} people; game ADE {:.3} m, FDE {:.3} m; constant velocity ADE {:.3} m, FDE {:.3} m ({} people fell back to constant velocity); {seconds:.1} s",
        a.file.display(),
        all.len(),
        game.people,
        game.ade(),
        game.fde(),
        cv.ade(),
        cv.fde(),
        fallback
    );
    println!("wrote {}", a.out.display());
    Ok(())
}

/// predictions.csv's rows of window `k`: per player and step, the game's, the true and the
/// constant-velocity position.
fn prediction_rows(
    k: usize,
    w: &Window,
    game: &[Vec<[f64; 2]>],
    cv: &[Vec<[f64; 2]>],
) -> Vec<Vec<String>> {
    let mut rows = Vec::new();
    for (i, id) in w.people.iter().enumerate() {
        for (s, ((g, t), b)) in game[i].iter().zip(&w.future[i]).zip(&cv[i]).enumerate() {
            let mut row = vec![
                k.to_string(),
                w.start_frame.to_string(),
                id.to_string(),
                (s + 1).to_string(),
            ];
            row.extend([g[0], g[1], t[0], t[1], b[0], b[1]].map(|v| v.to_string()));
            rows.push(row);
        }
    }
    rows
}

/// Up to `count` windows with at least two players (else any), evenly spaced over the scene.
fn figure_windows(all: &[Window], count: usize) -> Vec<usize> {
    let mut pool: Vec<usize> = (0..all.len()).filter(|&k| all[k].len() >= 2).collect();
    if pool.is_empty() {
        pool = (0..all.len()).collect();
    }
    let n = count.min(pool.len());
    (0..n)
        .map(|k| pool[(2 * k + 1) * pool.len() / (2 * n)])
        .collect()
}

fn path_track(
    label: Option<&str>,
    color: plotters::style::RGBColor,
    line: LineKind,
    points: Vec<[f64; 2]>,
    start: bool,
) -> Track {
    Track {
        label: label.map(str::to_string),
        color,
        line,
        points,
        start_marker: start,
        goal: None,
        footprint: None,
        poses: Vec::new(),
    }
}

fn draw_windows(
    path: &Path,
    file: &Path,
    all: &[Window],
    predictions: &[Vec<Vec<[f64; 2]>>],
    count: usize,
) -> Result<()> {
    let chosen = figure_windows(all, count);
    if chosen.is_empty() {
        return Ok(());
    }
    let grey = plotters::style::RGBColor(90, 90, 90);
    let scenes: Vec<Scene> = chosen
        .iter()
        .map(|&k| {
            let w = &all[k];
            let cv = constant_velocity(w);
            let mut tracks = Vec::new();
            for i in 0..w.len() {
                let first = i == 0;
                let last = *w.observed[i].last().expect("observed steps");
                let with_start = |v: &[[f64; 2]]| {
                    std::iter::once(last)
                        .chain(v.iter().copied())
                        .collect::<Vec<_>>()
                };
                let c = plot::color(i);
                tracks.push(path_track(
                    first.then_some("observed"),
                    grey,
                    LineKind::Solid,
                    w.observed[i].clone(),
                    true,
                ));
                tracks.push(path_track(
                    first.then_some("truth"),
                    c,
                    LineKind::Solid,
                    with_start(&w.future[i]),
                    false,
                ));
                tracks.push(path_track(
                    first.then_some("game"),
                    c,
                    LineKind::Dashed,
                    with_start(&predictions[k][i]),
                    false,
                ));
                tracks.push(path_track(
                    first.then_some("constant velocity"),
                    c,
                    LineKind::Faint,
                    with_start(&cv[i]),
                    false,
                ));
            }
            Scene {
                title: format!(
                    "{} frame {} ({} people)",
                    file.file_name()
                        .map(|f| f.to_string_lossy().to_string())
                        .unwrap_or_default(),
                    w.start_frame,
                    w.len()
                ),
                tracks,
                legend_title: Some("0.4 s steps".into()),
                ..Scene::default()
            }
        })
        .collect();
    let cols = if scenes.len() > 1 { 2 } else { 1 };
    let rows = scenes.len().div_ceil(cols) as u32;
    plot::plot_grid(path, &scenes, cols, (900 * cols as u32, 700 * rows))
}
