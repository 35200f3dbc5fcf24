//! The figures of `d3g learn` and `d3g run`: the fit at the learned parameters against the
//! demonstrations, the payload's path, and the frames of motion.gif.

use crate::output::solution_scene;
use crate::plot::{color, fitted_bounds, LineKind, Pose, Scene, Track};
use d3g::demo::Demo;
use d3g::pipeline::Fit;
use d3g::{Game, Trajectory};
use plotters::style::RGBColor;

/// Frames of motion.gif (at most; fewer for short horizons).
pub const GIF_FRAMES: usize = 36;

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
pub fn fit_scene(
    name: &str,
    game: &Game,
    demos: &[Demo],
    fits: &[Fit],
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
    let mut scene = solution_scene(game, &fits[0].motion, title);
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
    for fit in fits.iter().skip(1) {
        for (i, (r, tr)) in game.robots.iter().zip(&fit.motion).enumerate() {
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
                &demo.robots[i].states,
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

/// The payload's path (the centroid of the carriers: robots with a `payload_height` term),
/// drawn dashed black; `None` without a payload.
pub fn payload_track(game: &Game, trajs: &[Trajectory]) -> Option<Track> {
    let carriers: Vec<usize> = (0..game.robots.len())
        .filter(|&i| {
            game.robots[i]
                .terms
                .iter()
                .any(|t| t.term.name() == "payload_height")
        })
        .collect();
    if carriers.is_empty() {
        return None;
    }
    let k = carriers.len() as f64;
    let points = (0..=game.horizon)
        .map(|t| {
            carriers.iter().fold([0.0, 0.0], |c, &i| {
                let p = game.robots[i].model.kin_f64(&trajs[i].states[t]).pos;
                [c[0] + p[0] / k, c[1] + p[1] / k]
            })
        })
        .collect();
    Some(Track {
        label: Some("payload (centroid)".into()),
        color: RGBColor(30, 30, 30),
        line: LineKind::Dashed,
        points,
        start_marker: false,
        goal: None,
        footprint: None,
        poses: Vec::new(),
    })
}

/// Animation frames: the whole paths faint, the travelled part solid, footprints now.
pub fn motion_frames(game: &Game, trajs: &[Trajectory], name: &str) -> Vec<Scene> {
    let full = solution_scene(game, trajs, String::new());
    let bounds = fitted_bounds(&full);
    let payload = payload_track(game, trajs);
    let tt = game.horizon;
    let count = GIF_FRAMES.min(tt + 1).max(2);
    (0..count)
        .map(|k| {
            let t = (k * tt + (count - 1) / 2) / (count - 1);
            let mut scene = full.clone();
            scene.title = format!("{name}: t = {:.1} s", t as f64 * game.dt);
            scene.bounds = bounds;
            scene.footprint_note = None;
            let mut tracks = Vec::with_capacity(2 * scene.tracks.len());
            for tr in &scene.tracks {
                let mut faint = tr.clone();
                faint.line = LineKind::Faint;
                faint.label = None;
                faint.poses.clear();
                faint.start_marker = false;
                tracks.push(faint);
            }
            for (r, (tr, traj)) in game.robots.iter().zip(scene.tracks.iter().zip(trajs)) {
                let mut now = tr.clone();
                now.points.truncate(t + 1);
                now.poses = vec![Pose {
                    pos: now.points[t.min(now.points.len() - 1)],
                    heading: r.model.heading(&traj.states[t.min(traj.states.len() - 1)]),
                }];
                tracks.push(now);
            }
            if let Some(p) = &payload {
                let mut p = p.clone();
                p.points.truncate(t + 1);
                tracks.push(p);
            }
            scene.tracks = tracks;
            scene
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::output::trajectories;
    use crate::plot::{animate, plot_trajectories};
    use d3g::forward::{self, ForwardSettings, SolverKind};

    #[test]
    fn motion_frames_share_fixed_bounds_and_end_at_the_horizon() {
        let sc = d3g::scenario::builtin("formation-gap").unwrap().unwrap();
        let sol = forward::solve(
            &sc.game,
            &ForwardSettings::for_solver(SolverKind::BestResponse),
            None,
        )
        .unwrap();
        let trajs = trajectories(&sc.game, &sol);
        let frames = motion_frames(&sc.game, &trajs, "formation-gap");
        assert_eq!(frames.len(), GIF_FRAMES.min(sc.game.horizon + 1));
        let b = frames[0].bounds.expect("fixed bounds");
        assert!(frames.iter().all(|f| f.bounds == Some(b)));
        // The last frame's travelled tracks reach x^T; the first frame's are one point.
        let m = sc.game.robots.len();
        let last = &frames[frames.len() - 1].tracks[m..];
        assert!(last.iter().all(|t| t.points.len() == sc.game.horizon + 1));
        assert!(frames[0].tracks[m..].iter().all(|t| t.points.len() == 1));
        let dir = std::env::temp_dir().join(format!("d3g-frames-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        plot_trajectories(&dir.join("frame.png"), &frames[frames.len() / 2]).unwrap();
        animate(&dir.join("motion.gif"), &frames[..3], 100).unwrap();
        let gif = std::fs::read(dir.join("motion.gif")).unwrap();
        assert_eq!(&gif[..6], b"GIF89a");
    }
}
