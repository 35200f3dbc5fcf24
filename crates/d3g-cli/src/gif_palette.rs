//! One fixed colour palette for every frame of an animated GIF.
//!
//! plotters' GIF backend quantises each frame anew with NeuQuant, which was half the time
//! of a `d3g run` (about 1 s per scenario). Our figures are a few flat colours on white,
//! blended with white and with each other by anti-aliasing, so a fixed palette — the
//! figure colours exactly, their blends with white, greys and a colour cube — with each
//! pixel mapped to its nearest entry looks the same and costs almost nothing.

use std::collections::HashMap;

/// A GIF palette (≤ 256 colours) and the nearest-entry map of the colours seen so far.
pub struct FixedPalette {
    colors: Vec<[u8; 3]>,
    nearest: HashMap<[u8; 3], u8>,
}

/// Blend levels of each exact colour with white (1/8 … 7/8 of the way to white).
const WHITE_BLENDS: u32 = 7;
/// Grey levels from black to white.
const GREYS: u32 = 24;
/// Levels per channel of the colour cube.
const CUBE: u32 = 5;

impl FixedPalette {
    /// The palette for figures drawn in `exact` colours on white: those colours (first, so
    /// they map to themselves), white and black, the exact colours' blends with white,
    /// greys and a 5×5×5 colour cube; duplicates are dropped and the list is cut at 256.
    pub fn for_colors(exact: &[[u8; 3]]) -> Self {
        let mut colors: Vec<[u8; 3]> = Vec::with_capacity(256);
        let mut push = |c: [u8; 3]| {
            if colors.len() < 256 && !colors.contains(&c) {
                colors.push(c);
            }
        };
        push([255, 255, 255]);
        push([0, 0, 0]);
        for &c in exact {
            push(c);
        }
        for &c in exact {
            for k in 1..=WHITE_BLENDS {
                let t = k as f64 / (WHITE_BLENDS + 1) as f64;
                push(c.map(|v| (v as f64 + t * (255.0 - v as f64)).round() as u8));
            }
        }
        for k in 1..GREYS {
            let v = (255 * k / GREYS) as u8;
            push([v, v, v]);
        }
        let level = |k: u32| (255 * k / (CUBE - 1)) as u8;
        for r in 0..CUBE {
            for g in 0..CUBE {
                for b in 0..CUBE {
                    push([level(r), level(g), level(b)]);
                }
            }
        }
        FixedPalette {
            colors,
            nearest: HashMap::new(),
        }
    }

    /// The palette as GIF wants it: r, g, b bytes per entry.
    pub fn bytes(&self) -> Vec<u8> {
        self.colors.iter().flatten().copied().collect()
    }

    /// Index of the entry nearest to `c` (squared RGB distance; the first on ties).
    pub fn index(&mut self, c: [u8; 3]) -> u8 {
        if let Some(&i) = self.nearest.get(&c) {
            return i;
        }
        let dist = |p: &[u8; 3]| -> i32 {
            (0..3)
                .map(|k| (p[k] as i32 - c[k] as i32).pow(2))
                .sum::<i32>()
        };
        let mut best = 0usize;
        for (i, p) in self.colors.iter().enumerate() {
            if dist(p) < dist(&self.colors[best]) {
                best = i;
            }
        }
        let i = best as u8;
        self.nearest.insert(c, i);
        i
    }

    /// Maps an RGB buffer (3 bytes per pixel) to palette indices into `out` (cleared
    /// first). Runs of one colour, most of a figure, cost one comparison per pixel.
    pub fn map_rgb(&mut self, rgb: &[u8], out: &mut Vec<u8>) {
        out.clear();
        out.reserve(rgb.len() / 3);
        let mut last: Option<([u8; 3], u8)> = None;
        for px in rgb.chunks_exact(3) {
            let c = [px[0], px[1], px[2]];
            let i = match last {
                Some((lc, li)) if lc == c => li,
                _ => self.index(c),
            };
            last = Some((c, i));
            out.push(i);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_colours_white_and_black_map_to_themselves() {
        let exact = [[31, 119, 180], [255, 127, 14], [175, 175, 175]];
        let mut p = FixedPalette::for_colors(&exact);
        for c in exact.iter().chain(&[[255, 255, 255], [0, 0, 0]]) {
            let i = p.index(*c) as usize;
            assert_eq!(p.colors[i], *c);
        }
        assert!(p.colors.len() <= 256);
        assert_eq!(p.bytes().len(), 3 * p.colors.len());
    }

    #[test]
    fn other_colours_map_to_their_nearest_entry() {
        let mut p = FixedPalette::for_colors(&[[31, 119, 180]]);
        // Halfway between the colour and white: a blend entry is within a few units.
        let c = [143, 187, 218];
        let i = p.index(c) as usize;
        let got = p.colors[i];
        let d2: i32 = (0..3).map(|k| (got[k] as i32 - c[k] as i32).pow(2)).sum();
        assert!(d2 <= 3 * 12 * 12, "{c:?} -> {got:?}");
        // Brute force agrees on a sweep of colours.
        for r in (0..=255).step_by(37) {
            for g in (0..=255).step_by(41) {
                for b in (0..=255).step_by(43) {
                    let c = [r as u8, g as u8, b as u8];
                    let i = p.index(c) as usize;
                    let got = p.colors[i];
                    let d = |q: &[u8; 3]| -> i32 {
                        (0..3).map(|k| (q[k] as i32 - c[k] as i32).pow(2)).sum()
                    };
                    let best = p.colors.iter().map(d).min().unwrap();
                    assert_eq!(d(&got), best);
                }
            }
        }
    }

    #[test]
    fn map_rgb_gives_one_index_per_pixel() {
        let mut p = FixedPalette::for_colors(&[[214, 39, 40]]);
        let rgb = [255, 255, 255, 255, 255, 255, 214, 39, 40, 0, 0, 0];
        let mut out = vec![9; 7];
        p.map_rgb(&rgb, &mut out);
        assert_eq!(out.len(), 4);
        assert_eq!(out[0], out[1]);
        assert_eq!(p.colors[out[2] as usize], [214, 39, 40]);
        assert_eq!(p.colors[out[3] as usize], [0, 0, 0]);
    }
}
