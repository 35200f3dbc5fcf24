//! `d3g learn-joint STUDY.toml`: several scenarios (games) learned together, sharing the
//! parameters the study lists, with each game's learned.toml and the shared values.

use crate::io::{cell, write_csv, write_json};
use crate::learn_cmd::LearnOpts;
use crate::load::{load, Loaded};
use crate::outdir::{input, interrupted, safe_name, scenario_input, OutputDir};
use crate::solve::TransportArg;
use crate::Verdict;
use anyhow::{anyhow, bail, Context, Result};
use clap::Args;
use d3g::demo::Demo;
use d3g::learn::joint::shared_ties;
use d3g::learn::{JointLearner, JointPart, LearnResult, StopReason};
use d3g::pipeline::report::{fmt_value, stop_name};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Options of `d3g learn-joint`.
#[derive(Debug, Args)]
pub struct JointArgs {
    /// Study file: `[[game]]` tables (`scenario`, optional `demos` and `name`), `share`
    /// (parameter or tie names shared across the games) and an optional `[learning]`.
    pub study: PathBuf,
    #[command(flatten)]
    pub learn: LearnOpts,
    /// Output directory [default: out/<study file name>]; d3g replaces only its own files
    /// there.
    #[arg(short = 'o', long = "out", value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Write into an output folder that holds files d3g did not write (they are never
    /// removed or replaced).
    #[arg(long, help = crate::outdir::FORCE_HELP)]
    pub force: bool,
    /// No summary on the terminal.
    #[arg(short, long)]
    pub quiet: bool,
}

/// One game as loaded: its scenario, demonstrations and where they came from.
struct Game {
    name: String,
    loaded: Loaded,
    demos: Vec<Demo>,
    demo_text: String,
    /// The demonstration file, when the study names one.
    demo_file: Option<PathBuf>,
}

/// A shared value in `shared.csv` and `joint.json`.
#[derive(Serialize)]
struct SharedRecord {
    name: String,
    /// `game:robot` of every copy.
    copies: Vec<String>,
    init: f64,
    learned: f64,
    /// The copies' common true value (`None` if they differ).
    truth: Option<f64>,
}

#[derive(Serialize)]
struct GameRecord {
    name: String,
    origin: String,
    robots: usize,
    demos: String,
    initial_loss: f64,
    final_loss: f64,
}

#[derive(Serialize)]
struct JointRecord {
    study: String,
    stop: String,
    iterations: usize,
    initial_loss: f64,
    final_loss: f64,
    games: Vec<GameRecord>,
    shared: Vec<SharedRecord>,
}

/// Runs `d3g learn-joint`.
pub fn run(args: &JointArgs) -> Result<Verdict> {
    if args.learn.transport == TransportArg::Zenoh {
        bail!(
            "learn-joint runs in this process: --transport zenoh is not supported (learn one \
             game per `d3g learn --transport zenoh`, or drop the flag)"
        );
    }
    let origin = args.study.display().to_string();
    let text = std::fs::read_to_string(&args.study)
        .with_context(|| format!("cannot read study file `{origin}`"))?;
    let study = d3g::scenario::parse_study(&text, &origin).map_err(crate::load::scenario_error)?;
    let base = args.study.parent().unwrap_or(Path::new("."));
    let games = study
        .games
        .iter()
        .enumerate()
        .map(|(g, sg)| load_game(base, g, sg))
        .collect::<Result<Vec<_>>>()?;
    let stem = args
        .study
        .file_stem()
        .map_or("study".to_string(), |s| s.to_string_lossy().into_owned());
    let mut inputs = vec![input(&args.study, "study file")];
    for g in &games {
        inputs.extend(scenario_input(&g.loaded.spec));
        if let Some(d) = &g.demo_file {
            inputs.push(input(d, "demonstration file"));
        }
    }
    let out = OutputDir::begin(&out_target(args, &stem), &inputs, args.force)?;
    // The settings: the study's [learning] (else the first game's) under the flags.
    let mut first = games[0].loaded.scenario.clone();
    if let Some(l) = &study.learning {
        first.learning = l.clone();
    }
    let settings = args.learn.options(&first).settings(&first);
    let parts: Vec<JointPart> = games
        .iter()
        .map(|g| JointPart {
            name: g.name.clone(),
            game: g.loaded.scenario.game.clone(),
            demos: g.demos.clone(),
            ties: g.loaded.scenario.learning.ties.clone(),
        })
        .collect();
    let ties = shared_ties(&parts, &study.share).map_err(|e| anyhow!("{origin}: share: {e}"))?;
    let mut joint =
        JointLearner::new(parts, &ties, settings).map_err(|e| anyhow!("{origin}: {e}"))?;
    for (g, game) in games.iter().enumerate() {
        let layout = game.loaded.scenario.game.layout();
        for (d, demo) in game.demos.iter().enumerate() {
            joint.warm_start(g, d, demo.warm_start(&layout));
        }
    }
    let init: Vec<Vec<f64>> = games
        .iter()
        .flat_map(|g| g.loaded.scenario.init.clone())
        .collect();
    let quiet = args.quiet;
    let result = joint
        .run(&init, &mut |rec| {
            if !quiet && rec.iter.is_multiple_of(10) {
                eprintln!(
                    "learning: iteration {:>5}  loss {:.4e}",
                    rec.iter, rec.total
                );
            }
            !interrupted()
        })
        .map_err(|e| anyhow!("{origin}: {e}"))?;
    let record = write(&out, &origin, &games, &joint, &init, &result)?;
    out.commit()?;
    if !quiet {
        print_summary(&record, out_target(args, &stem));
    }
    let last = result
        .history
        .last()
        .ok_or_else(|| anyhow!("no iterations"))?;
    let converged = result.stop != StopReason::SolverFailure
        && last.forward_status.is_converged()
        && last.backward_status.is_converged();
    Ok(Verdict::of(
        result.stop == StopReason::Interrupted,
        converged,
    ))
}

fn out_target(args: &JointArgs, stem: &str) -> PathBuf {
    args.out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out").join(safe_name(stem)))
}

/// Game g: its scenario (relative to the study file, or a built-in) and demonstrations
/// (read, or generated from the scenario's `[learning]` table).
fn load_game(base: &Path, g: usize, sg: &d3g::scenario::StudyGame) -> Result<Game> {
    let spec = if crate::load::is_path(&sg.scenario) {
        base.join(&sg.scenario).display().to_string()
    } else {
        sg.scenario.clone()
    };
    let loaded = load(&spec).with_context(|| format!("game[{g}]"))?;
    crate::learn_cmd::preflight(&loaded)?;
    let (demos, demo_text, demo_file) = match &sg.demos {
        Some(file) => {
            let path = base.join(file);
            let demos = crate::demo_io::read(&path, &loaded.scenario.game)?;
            (demos, path.display().to_string(), Some(path))
        }
        None => {
            let spec = d3g::pipeline::DemoOptions::default().spec(&loaded.scenario);
            let demos = crate::learn_cmd::generate_demos(&loaded, &spec)?;
            (
                demos,
                format!("generated ({})", crate::learn_cmd::spec_text(&spec)),
                None,
            )
        }
    };
    let name = sg
        .name
        .clone()
        .unwrap_or_else(|| loaded.scenario.name.clone());
    Ok(Game {
        name,
        loaded,
        demos,
        demo_text,
        demo_file,
    })
}

/// joint.json, shared.csv, parameters.csv, history.csv and `<game>/learned.toml`.
fn write(
    out: &OutputDir,
    origin: &str,
    games: &[Game],
    joint: &JointLearner,
    init: &[Vec<f64>],
    result: &LearnResult,
) -> Result<JointRecord> {
    let dir = out.path();
    let per_game = joint.split(&result.params);
    let theta = joint.theta();
    // Stacked robot → (game, robot).
    let whose: Vec<(usize, usize)> = games
        .iter()
        .enumerate()
        .flat_map(|(g, game)| (0..game.loaded.scenario.game.robots.len()).map(move |i| (g, i)))
        .collect();
    let truth = |s: usize, k: usize| {
        let (g, i) = whose[s];
        games[g].loaded.scenario.game.robots[i].params[k].value
    };
    let shared: Vec<SharedRecord> = theta
        .ties()
        .iter()
        .map(|t| {
            let (s0, k0) = t.copies[0];
            let t0 = truth(s0, k0);
            SharedRecord {
                name: t.name.clone(),
                copies: t
                    .copies
                    .iter()
                    .map(|&(s, _)| format!("{}:{}", games[whose[s].0].name, whose[s].1))
                    .collect(),
                init: init[s0][k0],
                learned: result.params[s0][k0],
                truth: t
                    .copies
                    .iter()
                    .all(|&(s, k)| truth(s, k) == t0)
                    .then_some(t0),
            }
        })
        .collect();
    write_csv(
        &dir.join("shared.csv"),
        &["name", "copies", "init", "learned", "truth"],
        &shared
            .iter()
            .map(|s| {
                vec![
                    s.name.clone(),
                    s.copies.join(" "),
                    cell(s.init),
                    cell(s.learned),
                    s.truth.map_or(String::new(), cell),
                ]
            })
            .collect::<Vec<_>>(),
    )?;
    let mut rows = Vec::new();
    for (s, &(g, i)) in whose.iter().enumerate() {
        for (k, p) in games[g].loaded.scenario.game.robots[i]
            .params
            .iter()
            .enumerate()
        {
            if p.learnable {
                rows.push(vec![
                    games[g].name.clone(),
                    i.to_string(),
                    p.name.clone(),
                    cell(p.value),
                    cell(init[s][k]),
                    cell(result.params[s][k]),
                    theta
                        .tie_of(s, k)
                        .map_or(String::new(), |t| theta.ties()[t].name.clone()),
                ]);
            }
        }
    }
    write_csv(
        &dir.join("parameters.csv"),
        &[
            "game",
            "robot",
            "parameter",
            "truth",
            "init",
            "learned",
            "tie",
        ],
        &rows,
    )?;
    let game_loss = |rec: &d3g::learn::IterationRecord, g: usize| -> f64 {
        whose
            .iter()
            .zip(&rec.losses)
            .filter(|((gg, _), _)| *gg == g)
            .map(|(_, l)| l)
            .sum()
    };
    let mut header = vec!["iter".to_string(), "total".to_string()];
    header.extend(games.iter().map(|g| format!("loss.{}", g.name)));
    let history: Vec<Vec<String>> = result
        .history
        .iter()
        .map(|rec| {
            let mut row = vec![rec.iter.to_string(), cell(rec.total)];
            row.extend((0..games.len()).map(|g| cell(game_loss(rec, g))));
            row
        })
        .collect();
    write_csv(&dir.join("history.csv"), &header, &history)?;
    let (first, last) = (
        &result.history[0],
        &result.history[result.history.len() - 1],
    );
    let mut names: Vec<String> = Vec::new();
    for (g, game) in games.iter().enumerate() {
        // Two games of one scenario get distinct folders.
        let mut folder = safe_name(&game.name);
        if names.contains(&folder) {
            folder = format!("{folder}-{g}");
        }
        let sub = dir.join(&folder);
        crate::io::ensure_dir(&sub)?;
        let header = format!(
            "# Learned by d3g learn-joint from the study {origin} (game `{}`), together\n\
             # with {} other game(s); shared values in shared.csv.\n\n",
            game.name,
            games.len() - 1
        );
        let text = d3g::scenario::rewrite(&game.loaded.scenario, &per_game[g], &header);
        crate::io::write_atomic(&sub.join("learned.toml"), text.as_bytes())?;
        names.push(folder);
    }
    let record = JointRecord {
        study: origin.to_string(),
        stop: stop_name(result.stop),
        iterations: result.history.len() - 1,
        initial_loss: first.total,
        final_loss: last.total,
        games: games
            .iter()
            .enumerate()
            .map(|(g, game)| GameRecord {
                name: game.name.clone(),
                origin: game.loaded.origin.clone(),
                robots: game.loaded.scenario.game.robots.len(),
                demos: game.demo_text.clone(),
                initial_loss: game_loss(first, g),
                final_loss: game_loss(last, g),
            })
            .collect(),
        shared,
    };
    write_json(&dir.join("joint.json"), &record)?;
    Ok(record)
}

fn print_summary(r: &JointRecord, dir: PathBuf) {
    println!(
        "{}: {} game(s), {} iterations ({}), loss {:.4e} → {:.4e}",
        r.study,
        r.games.len(),
        r.iterations,
        r.stop,
        r.initial_loss,
        r.final_loss
    );
    for s in &r.shared {
        println!(
            "  shared {:<24} init {:>12}  learned {:>14}  truth {:>12}  ({} copies)",
            s.name,
            fmt_value(s.init),
            fmt_value(s.learned),
            s.truth.map_or("mixed".to_string(), fmt_value),
            s.copies.len()
        );
    }
    println!("  wrote: {}", dir.display());
}
