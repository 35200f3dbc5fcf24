//! Pedestrian tracks as games: windowing, the constant-velocity baseline and its metrics on
//! hand-made tracks, the game's reduction to constant velocity, and the gradient of the
//! shared-parameter loss against central finite differences.

use d3g::forward::ForwardSettings;
use d3g::tracks::learn::SharedObjective;
use d3g::tracks::{
    constant_velocity, predict_window, windows, Displacement, Frame, PedestrianSettings,
    SharedParams, TrackLearnSettings, Tracks, Window, WindowSpec,
};

/// Frames `0, 10, …` with each person's position given by `at(person, k)` (None: absent).
fn tracks(frames: &[i64], people: &[u64], at: impl Fn(u64, usize) -> Option<[f64; 2]>) -> Tracks {
    Tracks {
        frames: frames
            .iter()
            .enumerate()
            .map(|(k, &frame)| Frame {
                frame,
                people: people
                    .iter()
                    .filter_map(|&p| at(p, k).map(|q| (p, q)))
                    .collect(),
            })
            .collect(),
    }
}

#[test]
fn windows_are_runs_of_twenty_consecutive_frames_with_their_full_players() {
    let frames: Vec<i64> = (0..25).map(|k| 10 * k).collect();
    // Person 1 everywhere; 2 only in frames 0..20; 3 absent from frame 4.
    let t = tracks(&frames, &[1, 2, 3], |p, k| match p {
        1 => Some([k as f64, 0.0]),
        2 => (k < 20).then_some([0.0, k as f64]),
        _ => (k != 4).then_some([k as f64, 1.0]),
    });
    assert_eq!(t.frame_step(), Some(10));
    let w = windows(&t, WindowSpec::default());
    assert_eq!(w.len(), 6, "25 frames give 6 windows of 20");
    assert_eq!(w[0].people, vec![1, 2]);
    assert_eq!(w[0].start_frame, 0);
    assert_eq!(
        w[1].people,
        vec![1],
        "person 3 misses frame 4, person 2 frame 20"
    );
    assert_eq!(w[5].people, vec![1, 3]);
    assert_eq!(w[5].observed[0].len(), 8);
    assert_eq!(w[5].future[0].len(), 12);
    assert_eq!(w[5].observed[0][0], [5.0, 0.0]);
    assert_eq!(w[5].future[1][11], [24.0, 1.0]);
}

#[test]
fn a_gap_in_the_annotation_ends_a_run() {
    // 22 frames 10 apart, then a gap of 50, then 21 more: 3 + 2 windows.
    let mut frames: Vec<i64> = (0..22).map(|k| 10 * k).collect();
    frames.extend((0..21).map(|k| 260 + 10 * k));
    let t = tracks(&frames, &[7], |_, k| Some([k as f64, 0.0]));
    let w = windows(&t, WindowSpec::default());
    assert_eq!(w.len(), 5);
    assert_eq!(w[3].start_frame, 260);
}

fn straight_then(stop: bool) -> Window {
    // 1 m per step along x for the 8 observed steps; then straight on or standing.
    let observed = vec![(0..8).map(|k| [k as f64, 2.0]).collect()];
    let future = vec![(1..=12)
        .map(|k| [if stop { 7.0 } else { 7.0 + k as f64 }, 2.0])
        .collect()];
    Window {
        start_frame: 0,
        people: vec![1],
        observed,
        future,
    }
}

#[test]
fn constant_velocity_and_its_metrics_on_hand_made_tracks() {
    let w = straight_then(false);
    let mut d = Displacement::default();
    d.add(&constant_velocity(&w), &w.future);
    assert_eq!((d.ade(), d.fde(), d.people), (0.0, 0.0, 1));
    // Stopping at the last observed step: constant velocity is k m off after k steps.
    let w = straight_then(true);
    let mut d = Displacement::default();
    d.add(&constant_velocity(&w), &w.future);
    assert!((d.ade() - 6.5).abs() < 1e-12, "mean of 1..12");
    assert!((d.fde() - 12.0).abs() < 1e-12);
}

#[test]
fn the_game_of_a_person_walking_straight_is_constant_velocity() {
    // Preferred velocity = last velocity and κ = 1: zero acceleration is optimal, so the
    // equilibrium is the constant-velocity prediction (to the solver's tolerance).
    let w = straight_then(false);
    let p = predict_window(
        &w,
        &SharedParams::default(),
        &PedestrianSettings::default(),
        &ForwardSettings::default(),
    )
    .unwrap();
    assert_eq!(p.fallback, 0);
    for (a, b) in p.positions[0].iter().zip(&constant_velocity(&w)[0]) {
        assert!((a[0] - b[0]).abs() < 1e-8 && (a[1] - b[1]).abs() < 1e-8);
    }
}

/// Three people who meet (two walking towards each other, one turning): interacting
/// groups, so every shared parameter matters.
fn meeting() -> Vec<Window> {
    let mk = |p0: [f64; 2], v: [f64; 2], turn: f64| -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
        let pts: Vec<[f64; 2]> = (0..20)
            .map(|k| {
                let t = k as f64 * 0.4;
                [p0[0] + v[0] * t, p0[1] + v[1] * t + turn * t * t]
            })
            .collect();
        (pts[..8].to_vec(), pts[8..].to_vec())
    };
    let people = [
        mk([0.0, 0.0], [1.2, 0.0], 0.0),
        mk([9.0, 0.3], [-1.1, 0.0], 0.02),
        mk([4.0, -3.0], [0.1, 0.6], -0.03),
    ];
    let w = Window {
        start_frame: 0,
        people: vec![1, 2, 3],
        observed: people.iter().map(|p| p.0.clone()).collect(),
        future: people
            .iter()
            .map(|p| {
                p.1.iter()
                    .map(|q| [q[0] + 0.3 * (q[1] - 0.5).sin(), q[1]])
                    .collect()
            })
            .collect(),
    };
    vec![w]
}

#[test]
fn shared_parameter_gradient_matches_central_finite_differences() {
    let mut s = TrackLearnSettings::default();
    // To the rounding level (below what rounding leaves: newton stops where its steps no
    // longer halve ||K||); chord steps would stop just below a larger tol.
    s.forward.newton.tol = 1e-15;
    s.pedestrians.neighbour_radius = 4.0;
    let mut params = SharedParams::default();
    params.set(&[0.7, 0.9, 1.0, 0.3, 0.8]);
    let windows = meeting();
    let mut obj = SharedObjective::new(&windows, &params, &s).unwrap();
    assert_eq!(obj.groups(), 1, "the three people form one game");
    let v = params.current();
    let (_, grad, failed) = obj.evaluate(&v, true).unwrap();
    assert_eq!(failed, 0);
    assert_eq!(grad[2], 0.0, "the control weight is fixed");
    for j in [0, 1, 3, 4] {
        let h = 1e-5 * v[j];
        let mut vp = v;
        let mut vm = v;
        vp[j] += h;
        vm[j] -= h;
        let lp = obj.evaluate(&vp, false).unwrap().0;
        let lm = obj.evaluate(&vm, false).unwrap().0;
        let fd = (lp - lm) / (2.0 * h);
        let rel = (grad[j] - fd).abs() / fd.abs().max(1e-3);
        // Central differences of a loss solved to the rounding level (||K||∞ ≈ 1e-13): truncation ~h², rounding
        // ~1e-13/h; 1e-6 relative (or absolute below 1e-3) holds with margin.
        assert!(
            rel < 1e-6,
            "parameter {j}: adjoint {} vs FD {fd} (relative {rel:.2e})",
            grad[j]
        );
        assert!(
            grad[j].abs() > 1e-6,
            "parameter {j} must matter in this game"
        );
    }
}

#[test]
fn training_subsample_is_evenly_spaced_and_within_the_people_budget() {
    use d3g::tracks::window::subsample;
    let frames: Vec<i64> = (0..29).map(|k| 10 * k).collect();
    let t = tracks(&frames, &[1, 2, 3], |p, k| Some([k as f64, p as f64]));
    let all = windows(&t, WindowSpec::default());
    assert_eq!(all.len(), 10);
    let starts = |w: &[Window]| w.iter().map(|w| w.start_frame / 10).collect::<Vec<_>>();
    // 3 players per window: 9 people → 3 windows, at the middles of three equal parts.
    assert_eq!(starts(&subsample(&all, 30, 9)), vec![1, 5, 8]);
    assert_eq!(starts(&subsample(&all, 2, 1000)), vec![2, 7]);
    assert_eq!(subsample(&all, 30, 1).len(), 1, "at least one window");
    assert_eq!(subsample(&all, 30, 1000).len(), 10);
    assert!(subsample(&all, 0, 1000).is_empty());
}
