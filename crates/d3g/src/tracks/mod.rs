//! Real pedestrian tracks (the ETH/UCY format: `frame person x y`, positions only) as
//! dynamic games: windows of observed and predicted steps ([`window`]), the
//! constant-velocity baseline and the displacement metrics ([`baseline`]), one game per
//! window with a shared pedestrian cost ([`game`]), the shared parameters learned over many
//! windows ([`learn`]) and prediction ([`predict`]). File reading is `d3g-formats`' job;
//! this module only sees parsed frames.

pub mod baseline;
pub mod game;
pub mod learn;
pub mod predict;
pub mod window;

pub use baseline::{constant_velocity, Displacement};
pub use game::{PedestrianSettings, SharedParams, SHARED_NAMES};
pub use learn::{learn_shared, TrackLearnResult, TrackLearnSettings};
pub use predict::{predict_window, WindowPrediction};
pub use window::{windows, Window, WindowSpec};

/// One annotated frame of a scene: who is visible and where.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// The frame number of the video (steps by the scene's frame step).
    pub frame: i64,
    /// `(person id, position in metres)`, each person at most once.
    pub people: Vec<(u64, [f64; 2])>,
}

/// A scene's tracks: its annotated frames in increasing frame order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Tracks {
    /// Frames, strictly increasing in `frame`.
    pub frames: Vec<Frame>,
}

impl Tracks {
    /// Number of distinct people.
    pub fn people(&self) -> usize {
        let mut ids: Vec<u64> = self
            .frames
            .iter()
            .flat_map(|f| f.people.iter().map(|p| p.0))
            .collect();
        ids.sort_unstable();
        ids.dedup();
        ids.len()
    }

    /// The scene's frame step: the most common difference between consecutive frame
    /// numbers (annotated frames are evenly spaced in time; larger gaps are frames in which
    /// nobody was annotated). `None` with fewer than two frames.
    pub fn frame_step(&self) -> Option<i64> {
        let mut diffs: Vec<i64> = self
            .frames
            .windows(2)
            .map(|w| w[1].frame - w[0].frame)
            .collect();
        diffs.sort_unstable();
        let mut best = None;
        let mut k = 0;
        while k < diffs.len() {
            let run = diffs[k..].iter().take_while(|&&d| d == diffs[k]).count();
            if best.is_none_or(|(_, n)| run > n) {
                best = Some((diffs[k], run));
            }
            k += run;
        }
        best.map(|(d, _)| d)
    }
}
