//! Windows of the field's protocol: every run of `observed + predicted` consecutive annotated
//! frames (stride one frame); every person present in all of them is a player.

use super::Tracks;
use std::collections::HashMap;

/// Window lengths (in annotated frames).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WindowSpec {
    /// Observed steps (8 in the field's protocol: 3.2 s at 0.4 s).
    pub observed: usize,
    /// Predicted steps (12: 4.8 s).
    pub predicted: usize,
}

impl Default for WindowSpec {
    fn default() -> Self {
        WindowSpec {
            observed: 8,
            predicted: 12,
        }
    }
}

/// One window: the players' observed and future positions.
#[derive(Debug, Clone, PartialEq)]
pub struct Window {
    /// Frame number of the first observed frame.
    pub start_frame: i64,
    /// The players' person ids.
    pub people: Vec<u64>,
    /// Per player, the observed positions (`spec.observed` of them, oldest first).
    pub observed: Vec<Vec<[f64; 2]>>,
    /// Per player, the positions to predict (`spec.predicted`, after the last observed).
    pub future: Vec<Vec<[f64; 2]>>,
}

impl Window {
    /// Number of players.
    pub fn len(&self) -> usize {
        self.people.len()
    }

    /// Whether the window has no player.
    pub fn is_empty(&self) -> bool {
        self.people.is_empty()
    }
}

/// Every window of the scene with at least one player, in frame order. A window's frames
/// must be consecutive annotated frames one frame step apart ([`Tracks::frame_step`]); a gap
/// in the annotation ends a run.
pub fn windows(tracks: &Tracks, spec: WindowSpec) -> Vec<Window> {
    let len = spec.observed + spec.predicted;
    let frames = &tracks.frames;
    let Some(step) = tracks.frame_step() else {
        return Vec::new();
    };
    if spec.observed < 2 || spec.predicted == 0 || frames.len() < len {
        return Vec::new();
    }
    let maps: Vec<HashMap<u64, [f64; 2]>> = frames
        .iter()
        .map(|f| f.people.iter().copied().collect())
        .collect();
    let mut out = Vec::new();
    for s in 0..=frames.len() - len {
        let span = &frames[s..s + len];
        if span.windows(2).any(|w| w[1].frame - w[0].frame != step) {
            continue;
        }
        let mut people: Vec<u64> = frames[s]
            .people
            .iter()
            .map(|p| p.0)
            .filter(|id| maps[s..s + len].iter().all(|m| m.contains_key(id)))
            .collect();
        if people.is_empty() {
            continue;
        }
        people.sort_unstable();
        let track = |id: u64, range: std::ops::Range<usize>| -> Vec<[f64; 2]> {
            range.map(|k| maps[s + k][&id]).collect()
        };
        out.push(Window {
            start_frame: frames[s].frame,
            observed: people
                .iter()
                .map(|&id| track(id, 0..spec.observed))
                .collect(),
            future: people
                .iter()
                .map(|&id| track(id, spec.observed..len))
                .collect(),
            people,
        });
    }
    out
}

/// The training subsample of one scene: at most `max_windows` windows, and about
/// `max_people` players in all (the count of windows is cut to `max_people` over the
/// scene's mean players per window, at least one), evenly spaced over the scene. Windows one
/// frame apart overlap in 19 of 20 frames, and the people budget keeps a crowded scene from
/// outweighing a quiet one in the shared loss.
pub fn subsample(windows: &[Window], max_windows: usize, max_people: usize) -> Vec<Window> {
    if windows.is_empty() || max_windows == 0 || max_people == 0 {
        return Vec::new();
    }
    let mean = windows.iter().map(Window::len).sum::<usize>() as f64 / windows.len() as f64;
    let by_people = ((max_people as f64 / mean).floor() as usize).max(1);
    let n = max_windows.min(by_people).min(windows.len());
    (0..n)
        .map(|k| windows[(2 * k + 1) * windows.len() / (2 * n)].clone())
        .collect()
}
