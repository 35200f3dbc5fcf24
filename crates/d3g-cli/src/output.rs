//! The tables and records the commands write: trajectory CSV, solution JSON, plot scenes.

use crate::plot::{color, footprint_steps, LineKind, Scene, Track};
use d3g::forward::Solution;
use d3g::Game;
use serde::Serialize;

pub use d3g::Trajectory;
pub use d3g_formats::table::trajectory_table;

/// Every robot's trajectory in a solution.
pub fn trajectories(game: &Game, sol: &Solution) -> Vec<Trajectory> {
    d3g::trajectory::from_unknowns(game, &sol.z)
}

/// A robot as recorded in `solution.json`.
#[derive(Debug, Clone, Serialize)]
pub struct RobotRecord {
    /// Index.
    pub index: usize,
    /// Model name.
    pub model: String,
    /// Initial state.
    pub x0: Vec<f64>,
    /// Goal position.
    pub goal: [f64; 2],
    /// Cost `J_i` at the solution.
    pub cost: f64,
}

/// Message counts of the distributed solvers.
#[derive(Debug, Clone, Serialize)]
pub struct TrafficRecord {
    /// Point-to-point messages.
    pub messages: u64,
    /// Payload bytes.
    pub bytes: u64,
    /// Messages spent on max-consensus for global stopping rules.
    pub consensus_messages: u64,
    /// Communication rounds.
    pub rounds: u64,
}

/// The contents of `solution.json`.
#[derive(Debug, Clone, Serialize)]
pub struct SolutionRecord {
    /// Scenario name.
    pub scenario: String,
    /// Where the scenario came from (`builtin:NAME` or the file path).
    pub origin: String,
    /// Solver name.
    pub solver: String,
    /// `converged`, `max_iterations`, `diverged`, `singular` or `stalled`.
    pub status: d3g::forward::Status,
    /// Whether the status is `converged`.
    pub converged: bool,
    /// Iterations (newton) or rounds (distributed solvers).
    pub iterations: usize,
    /// Final `||K||∞`.
    pub residual: f64,
    /// Requested tolerance on `||K||∞`.
    pub tol: f64,
    /// Iteration limit.
    pub max_iters: usize,
    /// Per-robot costs.
    pub costs: Vec<f64>,
    /// Wall time of the solve (s).
    pub seconds: f64,
    /// Messages between neighbours (zero for `newton`).
    pub traffic: TrafficRecord,
    /// Horizon T (steps).
    pub horizon: usize,
    /// Step length (s).
    pub dt: f64,
    /// Robots.
    pub robots: Vec<RobotRecord>,
}

impl SolutionRecord {
    /// The record of a solve of `game`.
    pub fn new(
        scenario: &str,
        origin: &str,
        game: &Game,
        settings: &d3g::forward::ForwardSettings,
        sol: &Solution,
    ) -> Self {
        SolutionRecord {
            scenario: scenario.to_string(),
            origin: origin.to_string(),
            solver: sol.solver.name().to_string(),
            status: sol.status,
            converged: sol.status.is_converged(),
            iterations: sol.iterations,
            residual: sol.residual,
            tol: settings.tol(),
            max_iters: settings.max_iters(),
            costs: sol.costs.clone(),
            seconds: sol.seconds,
            traffic: TrafficRecord {
                messages: sol.traffic.messages,
                bytes: sol.traffic.bytes,
                consensus_messages: sol.traffic.consensus_messages,
                rounds: sol.traffic.rounds,
            },
            horizon: game.horizon,
            dt: game.dt,
            robots: game
                .robots
                .iter()
                .enumerate()
                .map(|(i, r)| RobotRecord {
                    index: i,
                    model: r.model.name().to_string(),
                    x0: r.x0.clone(),
                    goal: r.goal,
                    cost: sol.costs.get(i).copied().unwrap_or(f64::NAN),
                })
                .collect(),
        }
    }
}

/// The plot of a game's trajectories: one solid coloured track per robot with its start,
/// goal and footprints at t = 0, T/3, 2T/3, T, and the game's obstacles.
pub fn solution_scene(game: &Game, trajs: &[Trajectory], title: String) -> Scene {
    let steps = footprint_steps(game.horizon);
    let first = game.robots.first().map(|r| r.model.name().to_string());
    let homogeneous = game
        .robots
        .iter()
        .all(|r| Some(r.model.name()) == first.as_deref());
    let tracks = game
        .robots
        .iter()
        .zip(trajs)
        .enumerate()
        .map(|(i, (r, tr))| {
            let label = if homogeneous {
                format!("robot {i}")
            } else {
                format!("robot {i} ({})", r.model.name())
            };
            let mut track = Track::from_states(
                r.model.as_ref(),
                &tr.states,
                Some(label),
                color(i),
                LineKind::Solid,
                &steps,
            );
            track.goal = Some(r.goal);
            track
        })
        .collect();
    let note = steps
        .iter()
        .map(|t| t.to_string())
        .collect::<Vec<_>>()
        .join(", ");
    Scene {
        title,
        obstacles: game.obstacles.clone(),
        tracks,
        legend_title: if homogeneous {
            first.map(|m| format!("model: {m}"))
        } else {
            None
        },
        footprint_note: Some(format!("at t = {note}")),
        bounds: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plot::{plot_loss, plot_trajectories};
    use d3g::cost::{Control, Goal, Obstacle, ObstacleTerm};
    use d3g::forward::{solve, ForwardSettings, SolverKind};
    use d3g::{Graph, GraphKind, Robot};
    use std::sync::Arc;

    /// A double integrator, a unicycle and a planar quadrotor around an obstacle.
    fn mixed_game() -> Game {
        let specs = [
            ("double_integrator", vec![0.0, 0.0, 0.0, 0.0], [3.0, 2.0]),
            ("burger", vec![0.0, 1.0, 0.3, 0.0], [2.5, 2.5]),
            (
                "planar_quadrotor",
                vec![0.0, 2.0, 0.0, 0.0, 0.0, 0.0],
                [2.0, 3.0],
            ),
        ];
        let robots: Vec<Robot> = specs
            .iter()
            .map(|(model, x0, goal)| {
                let mut r = Robot::new(d3g::model::builtin(model).unwrap(), x0.clone(), *goal);
                r.add_term(Arc::new(Goal), 1.0, Some(10.0));
                r.add_term(Arc::new(Control::default()), 0.1, None);
                r.add_term(Arc::new(ObstacleTerm), 0.1, None);
                r
            })
            .collect();
        let pos: Vec<[f64; 2]> = robots.iter().map(|r| [r.x0[0], r.x0[1]]).collect();
        Game {
            horizon: 30,
            dt: 0.1,
            graph: Graph::build(&GraphKind::Path, robots.len(), &pos).unwrap(),
            robots,
            obstacles: vec![Obstacle {
                center: [1.5, 1.4],
                radius: 0.35,
            }],
        }
    }

    #[test]
    fn heterogeneous_table_is_the_union_of_names_with_empty_cells() {
        let game = mixed_game();
        let sol = solve(
            &game,
            &ForwardSettings::for_solver(SolverKind::Newton),
            None,
        )
        .unwrap();
        let trajs = trajectories(&game, &sol);
        let (header, rows) = trajectory_table(&game, &trajs);
        let expect = "robot,t,px,py,vx,vy,heading,v,phi,omega,ax,ay,a,f1,f2";
        assert_eq!(header.join(","), expect);
        assert_eq!(rows.len(), 3 * 31);
        let col = |name: &str| header.iter().position(|h| h == name).unwrap();
        // Double integrator at t = 0: its states and controls, nothing of the others.
        let r0 = &rows[0];
        assert!(!r0[col("vx")].is_empty() && !r0[col("ax")].is_empty());
        assert!(
            r0[col("heading")].is_empty() && r0[col("a")].is_empty() && r0[col("f1")].is_empty()
        );
        // Unicycle at t = T: states, no controls; `omega` is its control, so empty.
        let r1 = &rows[31 + 30];
        assert!(
            !r1[col("heading")].is_empty()
                && r1[col("a")].is_empty()
                && r1[col("omega")].is_empty()
        );
        assert!(r1[col("vx")].is_empty());
        // Quadrotor: `omega` is a state, present at t = T too.
        let r2 = &rows[62 + 30];
        assert!(!r2[col("omega")].is_empty() && r2[col("f1")].is_empty());
        let v: f64 = r2[col("phi")].parse().unwrap();
        assert_eq!(v, trajs[2].states[30][4]);
    }

    #[test]
    fn plots_render_to_png_and_svg() {
        let game = mixed_game();
        let sol = solve(
            &game,
            &ForwardSettings::for_solver(SolverKind::Newton),
            None,
        )
        .unwrap();
        let trajs = trajectories(&game, &sol);
        let mut scene = solution_scene(&game, &trajs, "mixed — newton (converged)".into());
        // A dashed and a faint copy, as the learning plots will use.
        let mut dashed = scene.tracks[0].clone();
        dashed.line = LineKind::Dashed;
        dashed.label = Some("dashed".into());
        dashed.points.iter_mut().for_each(|p| p[1] -= 0.3);
        let mut faint = scene.tracks[1].clone();
        faint.line = LineKind::Faint;
        faint.label = Some("demo (faint)".into());
        faint.points.iter_mut().for_each(|p| p[1] += 0.3);
        faint.poses.clear();
        scene.tracks.extend([dashed, faint]);
        let dir = std::env::temp_dir().join(format!("d3g-cli-plots-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for ext in ["png", "svg"] {
            let p = dir.join(format!("mixed.{ext}"));
            plot_trajectories(&p, &scene).unwrap();
            let bytes = std::fs::read(&p).unwrap();
            assert!(bytes.len() > 1000);
            if ext == "png" {
                assert_eq!(&bytes[1..4], b"PNG");
            } else {
                let s = String::from_utf8(bytes).unwrap();
                assert!(s.contains("<svg") && s.contains("robot 2 (planar_quadrotor)"));
            }
        }
        let series = vec![
            (
                "robot 0".to_string(),
                (0..50).map(|k| 10.0 * 0.8f64.powi(k)).collect(),
            ),
            (
                "robot 1".to_string(),
                (0..50)
                    .map(|k| if k == 20 { 0.0 } else { 5.0 * 0.85f64.powi(k) })
                    .collect(),
            ),
            (
                "total".to_string(),
                (0..50)
                    .map(|k| 10.0 * 0.8f64.powi(k) + 5.0 * 0.85f64.powi(k))
                    .collect(),
            ),
        ];
        for ext in ["png", "svg"] {
            plot_loss(&dir.join(format!("loss.{ext}")), &series, "loss").unwrap();
        }
        assert!(plot_trajectories(&dir.join("x.pdf"), &scene).is_err());
        if std::env::var_os("D3G_KEEP_PLOTS").is_none() {
            std::fs::remove_dir_all(&dir).unwrap();
        } else {
            eprintln!("plots kept in {}", dir.display());
        }
    }
}
