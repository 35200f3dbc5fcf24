//! Plots: robot trajectories in the plane and loss curves.
//!
//! Text is rendered with the DejaVu Sans font bundled in the binary (plotters' `ab_glyph`
//! backend), so no system font library is needed. Every figure is drawn by one generic
//! function and rendered to PNG or SVG depending on the file extension; files are written
//! atomically (see [`crate::io`]).

use crate::gif_palette::FixedPalette;
use crate::io::{with_atomic_path, write_atomic};
use anyhow::{anyhow, bail, Result};
use d3g::cost::Obstacle;
use d3g::model::{DynModel, Footprint};
use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::Path;
use std::sync::Once;

/// Pixel size of every figure (PNG pixels, SVG user units).
pub const SIZE: (u32, u32) = (1000, 800);
const FONT: &str = "sans-serif";
const ROW: i32 = 24;

/// Distinct line colours (matplotlib's tab10 without its grey, which obstacles use).
pub const PALETTE: [RGBColor; 9] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];
const OBSTACLE_FILL: RGBColor = RGBColor(175, 175, 175);
const OBSTACLE_EDGE: RGBColor = RGBColor(110, 110, 110);

/// Colour of the i-th series (cycles through [`PALETTE`]).
pub fn color(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// Registers the bundled fonts with plotters (idempotent).
fn register_fonts() -> Result<()> {
    static ONCE: Once = Once::new();
    let mut result = Ok(());
    ONCE.call_once(|| {
        let fonts: [(&str, FontStyle, &'static [u8]); 4] = [
            (FONT, FontStyle::Normal, dejavu::sans::regular()),
            (FONT, FontStyle::Bold, dejavu::sans::bold()),
            (FONT, FontStyle::Italic, dejavu::sans::oblique()),
            ("monospace", FontStyle::Normal, dejavu::sans_mono::regular()),
        ];
        for (name, style, bytes) in fonts {
            if plotters::style::register_font(name, style, bytes).is_err() {
                result = Err(anyhow!("the bundled font {name} could not be loaded"));
            }
        }
    });
    result
}

/// How a trajectory's line is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LineKind {
    /// Solid, full colour (a solution or a fit).
    Solid,
    /// Dashed, full colour.
    Dashed,
    /// Solid, thin and pale (demonstrations in the background).
    Faint,
}

/// A robot's pose for drawing its footprint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Position (m).
    pub pos: [f64; 2],
    /// Heading (rad); `None` draws the footprint as a circle of its radius.
    pub heading: Option<f64>,
}

/// One path in the plane.
#[derive(Debug, Clone)]
pub struct Track {
    /// Legend label; `None` keeps the track out of the legend.
    pub label: Option<String>,
    /// Line colour.
    pub color: RGBColor,
    /// Line style.
    pub line: LineKind,
    /// Positions (m), in time order.
    pub points: Vec<[f64; 2]>,
    /// Draw a start marker (circle) at the first point.
    pub start_marker: bool,
    /// Goal marker (cross).
    pub goal: Option<[f64; 2]>,
    /// Footprint size, drawn at each of `poses`.
    pub footprint: Option<Footprint>,
    /// Poses at which the footprint is drawn.
    pub poses: Vec<Pose>,
}

impl Track {
    /// A track from a robot's states `x^0..x^T`: positions from the model's kinematics, the
    /// footprint drawn at the time steps `footprint_steps` (out-of-range steps are skipped),
    /// a start marker, and no goal (set `goal` yourself).
    pub fn from_states(
        model: &dyn DynModel,
        states: &[Vec<f64>],
        label: Option<String>,
        color: RGBColor,
        line: LineKind,
        footprint_steps: &[usize],
    ) -> Track {
        let points = states
            .iter()
            .map(|x| model.kin_f64(x).pos)
            .collect::<Vec<_>>();
        let poses = footprint_steps
            .iter()
            .filter(|&&t| t < states.len())
            .map(|&t| Pose {
                pos: points[t],
                heading: model.heading(&states[t]),
            })
            .collect();
        Track {
            label,
            color,
            line,
            points,
            start_marker: true,
            goal: None,
            footprint: Some(model.footprint()),
            poses,
        }
    }
}

/// Everything [`plot_trajectories`] draws.
#[derive(Debug, Clone, Default)]
pub struct Scene {
    /// Figure title.
    pub title: String,
    /// Circular obstacles (drawn to scale, filled grey).
    pub obstacles: Vec<Obstacle>,
    /// Paths, drawn in order (later ones on top).
    pub tracks: Vec<Track>,
    /// Heading line of the legend (e.g. the robots' model).
    pub legend_title: Option<String>,
    /// Legend text for the footprints, e.g. `footprint at t = 0, 10, 20, 30`.
    pub footprint_note: Option<String>,
    /// Fixed axis ranges `[x0, x1, y0, y1]` (animation frames share them); `None` fits the
    /// tracks and obstacles.
    pub bounds: Option<[f64; 4]>,
}

/// The time steps 0, T/3, 2T/3, T (rounded, without repeats).
pub fn footprint_steps(horizon: usize) -> Vec<usize> {
    let mut steps: Vec<usize> = (0..=3).map(|k| (k * horizon + 1) / 3).collect();
    steps.dedup();
    steps
}

type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// A figure that can be drawn on any plotters backend.
trait Figure {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB>;
}

/// Renders `fig` to `path`: PNG for `.png`, SVG for `.svg`.
fn render(path: &Path, fig: &impl Figure) -> Result<()> {
    render_sized(path, fig, SIZE)
}

/// Renders `fig` to `path` at `size` pixels: PNG for `.png`, SVG for `.svg`.
fn render_sized(path: &Path, fig: &impl Figure, size: (u32, u32)) -> Result<()> {
    register_fonts()?;
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase());
    match ext.as_deref() {
        Some("png") => with_atomic_path(path, |tmp| {
            let root = BitMapBackend::new(tmp, size).into_drawing_area();
            fig.draw(&root)
                .map_err(|e| anyhow!("drawing failed: {e}"))?;
            root.present()
                .map_err(|e| anyhow!("cannot encode the PNG: {e}"))?;
            Ok(())
        }),
        Some("svg") => {
            let mut svg = String::new();
            {
                let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
                fig.draw(&root)
                    .map_err(|e| anyhow!("drawing `{}` failed: {e}", path.display()))?;
                root.present()
                    .map_err(|e| anyhow!("drawing `{}` failed: {e}", path.display()))?;
            }
            write_atomic(path, svg.as_bytes())
        }
        _ => bail!(
            "cannot plot to `{}`: the file name must end in .png or .svg",
            path.display()
        ),
    }
}

/// Draws the scene (equal-aspect axes in metres, legend on the right) to a `.png` or `.svg`.
pub fn plot_trajectories(path: &Path, scene: &Scene) -> Result<()> {
    render(path, scene)
}

/// Draws several scenes in a grid of `cols` columns (row by row) into one `.png` or `.svg`
/// of `size` pixels: several panels that share a legend style, e.g. a few windows of a
/// pedestrian scene.
pub fn plot_grid(path: &Path, scenes: &[Scene], cols: usize, size: (u32, u32)) -> Result<()> {
    struct Grid<'a>(&'a [Scene], usize);
    impl Figure for Grid<'_> {
        fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
            root.fill(&WHITE)?;
            let cols = self.1.max(1);
            let rows = self.0.len().div_ceil(cols).max(1);
            for (area, scene) in root.split_evenly((rows, cols)).iter().zip(self.0) {
                scene.draw(area)?;
            }
            Ok(())
        }
    }
    if scenes.is_empty() {
        bail!("cannot draw `{}`: no panels", path.display());
    }
    render_sized(path, &Grid(scenes, cols), size)
}

/// Pixel size of animation frames (smaller than figures: GIFs grow with the area).
pub const FRAME_SIZE: (u32, u32) = (720, 576);

/// Writes an animated GIF, one frame per scene, `delay_ms` per frame. Frames should share
/// fixed `bounds`, or the axes jump between frames. Every frame uses one fixed palette
/// built from the figure colours ([`FixedPalette`]), not a per-frame quantisation.
pub fn animate(path: &Path, frames: &[Scene], delay_ms: u32) -> Result<()> {
    register_fonts()?;
    if frames.is_empty() {
        bail!(
            "cannot write `{}`: an animation needs frames",
            path.display()
        );
    }
    let (w, h) = FRAME_SIZE;
    let mut palette = FixedPalette::for_colors(&figure_colors());
    let mut rgb = vec![0u8; 3 * (w * h) as usize];
    let mut indices = Vec::new();
    with_atomic_path(path, |tmp| {
        let file = std::io::BufWriter::new(std::fs::File::create(tmp)?);
        let mut encoder = gif::Encoder::new(file, w as u16, h as u16, &palette.bytes())
            .map_err(|e| anyhow!("cannot start the GIF: {e}"))?;
        encoder
            .set_repeat(gif::Repeat::Infinite)
            .map_err(|e| anyhow!("cannot start the GIF: {e}"))?;
        for f in frames {
            {
                let root = BitMapBackend::with_buffer(&mut rgb, FRAME_SIZE).into_drawing_area();
                f.draw(&root)
                    .map_err(|e| anyhow!("drawing a frame failed: {e}"))?;
                root.present()
                    .map_err(|e| anyhow!("drawing a frame failed: {e}"))?;
            }
            palette.map_rgb(&rgb, &mut indices);
            let frame = gif::Frame {
                width: w as u16,
                height: h as u16,
                delay: delay_ms.div_ceil(10).min(u16::MAX as u32) as u16,
                buffer: std::borrow::Cow::Borrowed(&indices),
                ..gif::Frame::default()
            };
            encoder
                .write_frame(&frame)
                .map_err(|e| anyhow!("cannot encode a GIF frame: {e}"))?;
        }
        let mut file = encoder
            .into_inner()
            .map_err(|e| anyhow!("cannot finish the GIF: {e}"))?;
        std::io::Write::flush(&mut file)?;
        Ok(())
    })
}

/// The flat colours figures are drawn in (series, obstacles, grid, text), which the GIF
/// palette holds exactly.
fn figure_colors() -> Vec<[u8; 3]> {
    let greys = [238, 244, 215, 180, 110, 90, 60, 30];
    PALETTE
        .iter()
        .chain(&[OBSTACLE_FILL, OBSTACLE_EDGE])
        .map(|c| [c.0, c.1, c.2])
        .chain(greys.iter().map(|&v| [v, v, v]))
        .collect()
}

/// The bounds [`Scene`] would fit to its tracks and obstacles.
pub fn fitted_bounds(scene: &Scene) -> Option<[f64; 4]> {
    scene_bounds(scene)
}

/// Draws loss curves with a logarithmic y axis against the iteration, one line per series
/// (a series labelled `total` is drawn thick and black). Non-positive or non-finite values
/// leave gaps. Writes a `.png` or `.svg`.
#[allow(dead_code)] // used by the learning commands
pub fn plot_loss(path: &Path, series: &[(String, Vec<f64>)], title: &str) -> Result<()> {
    render(path, &LossFigure { series, title })
}

/// A log-log chart: one line with markers per series of `(x, y)` points, legend in the
/// lower right (where growing timings leave room); ticks on the x axis at the series' x
/// values. Non-positive or non-finite points are left out. An optional
/// `reference` draws a dashed horizontal line at `y` with its label in the legend. Writes a
/// `.png` or `.svg`.
pub fn plot_loglog(path: &Path, chart: &LogLogChart<'_>) -> Result<()> {
    render(path, chart)
}

/// Ticks of a logarithmic axis on `[lo, hi]`: 1, 2 and 5 times the powers of ten (every
/// integer multiple when that gives fewer than four).
fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let ticks = |mults: &[f64]| -> Vec<f64> {
        let (a, b) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
        (a..=b)
            .flat_map(|k| mults.iter().map(move |m| m * 10f64.powi(k)))
            .filter(|v| (lo..=hi).contains(v))
            .collect()
    };
    let t = ticks(&[1.0, 2.0, 5.0]);
    if t.len() >= 4 || !(lo > 0.0 && hi > lo) {
        t
    } else {
        ticks(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0])
    }
}

/// A tick label: up to three significant digits, plain between 1e-3 and 1e5, else
/// scientific.
fn short_number(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    if (1e-3..1e5).contains(&v.abs()) {
        let digits = (2 - v.abs().log10().floor() as i32).max(0) as usize;
        let s = format!("{v:.digits$}");
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        }
    } else {
        format!("{v:.0e}")
    }
}

/// What [`plot_loglog`] draws.
pub struct LogLogChart<'a> {
    /// Title above the chart.
    pub title: &'a str,
    /// x-axis label.
    pub x_desc: &'a str,
    /// y-axis label.
    pub y_desc: &'a str,
    /// `(label, points)` per line.
    pub series: &'a [(String, Vec<(f64, f64)>)],
    /// A dashed horizontal reference line `(y, label)`.
    pub reference: Option<(f64, &'a str)>,
}

impl Figure for LogLogChart<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        let ok = |p: &&(f64, f64)| p.0.is_finite() && p.0 > 0.0 && p.1.is_finite() && p.1 > 0.0;
        let points = || self.series.iter().flat_map(|(_, v)| v.iter().filter(ok));
        let span = |vals: Vec<f64>, pad: f64| {
            let lo = vals.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            if lo <= hi {
                (lo / pad, hi * pad)
            } else {
                (1.0, 10.0)
            }
        };
        let (x0, x1) = span(points().map(|p| p.0).collect(), 1.15);
        let mut ys: Vec<f64> = points().map(|p| p.1).collect();
        if let Some((y, _)) = self.reference {
            ys.push(y);
        }
        let (y0, y1) = span(ys, 2.0);
        let mut xticks: Vec<f64> = points().map(|p| p.0).collect();
        xticks.sort_by(f64::total_cmp);
        xticks.dedup();
        let mut chart = ChartBuilder::on(root)
            .caption(self.title, (FONT, 26))
            .margin(15)
            .x_label_area_size(50)
            .y_label_area_size(80)
            .build_cartesian_2d(
                (x0..x1).log_scale().with_key_points(xticks),
                (y0..y1).log_scale().with_key_points(log_ticks(y0, y1)),
            )?;
        chart
            .configure_mesh()
            .x_desc(self.x_desc)
            .y_desc(self.y_desc)
            .axis_desc_style((FONT, 18))
            .label_style((FONT, 15))
            .x_labels(20)
            .y_labels(40)
            .x_label_formatter(&|v| short_number(*v))
            .y_label_formatter(&|v| short_number(*v))
            .light_line_style(RGBColor(238, 238, 238))
            .bold_line_style(RGBColor(215, 215, 215))
            .draw()?;
        if let Some((y, label)) = self.reference {
            let style = BLACK.mix(0.6).stroke_width(2);
            chart
                .draw_series(std::iter::once(DashedPathElement::new(
                    vec![(x0, y), (x1, y)],
                    8,
                    6,
                    style,
                )))?
                .label(label)
                .legend(move |(x, y)| {
                    DashedPathElement::new(vec![(x, y), (x + 24, y)], 6, 4, style)
                });
        }
        for (k, (label, values)) in self.series.iter().enumerate() {
            let style = color(k).stroke_width(2);
            let pts: Vec<(f64, f64)> = values.iter().filter(ok).copied().collect();
            chart.draw_series(pts.iter().map(|&p| Circle::new(p, 4, style.filled())))?;
            chart
                .draw_series(LineSeries::new(pts, style))?
                .label(label.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
        }
        chart
            .configure_series_labels()
            .label_font((FONT, 16))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(180, 180, 180))
            .position(SeriesLabelPosition::LowerRight)
            .draw()?;
        Ok(())
    }
}

/// Axis-aligned bounds of everything in the scene.
fn scene_bounds(scene: &Scene) -> Option<[f64; 4]> {
    let mut b = [
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    ];
    let mut add = |p: [f64; 2], r: f64| {
        if p[0].is_finite() && p[1].is_finite() {
            b[0] = b[0].min(p[0] - r);
            b[1] = b[1].max(p[0] + r);
            b[2] = b[2].min(p[1] - r);
            b[3] = b[3].max(p[1] + r);
        }
    };
    for o in &scene.obstacles {
        add(o.center, o.radius);
    }
    for t in &scene.tracks {
        t.points.iter().for_each(|&p| add(p, 0.0));
        if let Some(g) = t.goal {
            add(g, 0.0);
        }
        let r = t.footprint.map_or(0.0, |f| f.radius());
        t.poses.iter().for_each(|p| add(p.pos, r));
    }
    (b[0] <= b[1]).then_some(b)
}

/// Ranges with equal metres per pixel on both axes for a plotting area of `w`×`h` pixels.
fn equal_aspect(b: [f64; 4], w: u32, h: u32) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
    let (dx, dy) = (b[1] - b[0], b[3] - b[2]);
    let pad = (0.06 * dx.max(dy)).max(0.25);
    let (cx, cy) = (0.5 * (b[0] + b[1]), 0.5 * (b[2] + b[3]));
    let (w, h) = (f64::from(w.max(1)), f64::from(h.max(1)));
    let scale = ((dx + 2.0 * pad) / w).max((dy + 2.0 * pad) / h);
    let (hx, hy) = (0.5 * w * scale, 0.5 * h * scale);
    (cx - hx..cx + hx, cy - hy..cy + hy)
}

fn circle_points(c: [f64; 2], r: f64, n: usize) -> Vec<(f64, f64)> {
    (0..n)
        .map(|k| {
            let a = std::f64::consts::TAU * k as f64 / n as f64;
            (c[0] + r * a.cos(), c[1] + r * a.sin())
        })
        .collect()
}

/// Outline of a footprint at a pose: the rotated rectangle, or a circle without heading.
fn footprint_outline(f: Footprint, p: Pose) -> Vec<(f64, f64)> {
    match p.heading {
        Some(th) if th.is_finite() => {
            let (s, c) = th.sin_cos();
            let (hl, hw) = (0.5 * f.length, 0.5 * f.width);
            [(hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw)]
                .iter()
                .map(|&(a, b)| (p.pos[0] + c * a - s * b, p.pos[1] + s * a + c * b))
                .collect()
        }
        _ => circle_points(p.pos, f.radius(), 40),
    }
}

fn finite(p: [f64; 2]) -> bool {
    p[0].is_finite() && p[1].is_finite()
}

/// The runs of finite points of a path (a diverged solve leaves gaps, not garbage lines).
fn finite_segments(points: &[[f64; 2]]) -> Vec<Vec<(f64, f64)>> {
    let mut segs: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut open = false;
    for &p in points {
        if finite(p) {
            if !open {
                segs.push(Vec::new());
                open = true;
            }
            segs.last_mut().expect("opened").push((p[0], p[1]));
        } else {
            open = false;
        }
    }
    segs
}

fn closed(mut pts: Vec<(f64, f64)>) -> Vec<(f64, f64)> {
    if let Some(&first) = pts.first() {
        pts.push(first);
    }
    pts
}

fn line_style(color: RGBColor, line: LineKind) -> ShapeStyle {
    match line {
        LineKind::Solid => color.stroke_width(3),
        LineKind::Dashed => color.stroke_width(2),
        LineKind::Faint => color.mix(0.4).stroke_width(2),
    }
}

impl Figure for Scene {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        let root = root.titled(&self.title, (FONT, 26))?;
        let (w, _) = root.dim_in_pixel();
        let legend_w = legend_width(&root, self)?.min(w as i32 / 3);
        let (area, legend) = root.split_horizontally(w as i32 - legend_w);

        // Measure the plotting area first, then pick ranges with equal scales on both axes.
        let (pw, ph) = scene_chart_builder(&area)
            .build_cartesian_2d(0.0..1.0, 0.0..1.0)?
            .plotting_area()
            .dim_in_pixel();
        let bounds = self
            .bounds
            .or_else(|| scene_bounds(self))
            .unwrap_or([-1.0, 1.0, -1.0, 1.0]);
        let (xr, yr) = equal_aspect(bounds, pw, ph);
        let mut chart = scene_chart_builder(&area).build_cartesian_2d(xr, yr)?;
        chart
            .configure_mesh()
            .x_desc("x (m)")
            .y_desc("y (m)")
            .axis_desc_style((FONT, 18))
            .label_style((FONT, 15))
            .max_light_lines(4)
            .light_line_style(RGBColor(244, 244, 244))
            .bold_line_style(RGBColor(215, 215, 215))
            .draw()?;

        for o in &self.obstacles {
            let pts = circle_points(o.center, o.radius, 72);
            chart.draw_series(std::iter::once(Polygon::new(
                pts.clone(),
                OBSTACLE_FILL.filled(),
            )))?;
            chart.draw_series(std::iter::once(PathElement::new(
                closed(pts),
                OBSTACLE_EDGE.stroke_width(1),
            )))?;
        }
        for t in &self.tracks {
            let Some(f) = t.footprint else { continue };
            let alpha = if t.line == LineKind::Faint { 0.5 } else { 1.0 };
            for &p in t.poses.iter().filter(|p| finite(p.pos)) {
                let pts = footprint_outline(f, p);
                chart.draw_series(std::iter::once(Polygon::new(
                    pts.clone(),
                    t.color.mix(0.22 * alpha).filled(),
                )))?;
                chart.draw_series(std::iter::once(PathElement::new(
                    closed(pts),
                    t.color.mix(0.9 * alpha).stroke_width(1),
                )))?;
                if let Some(th) = p.heading.filter(|h| h.is_finite()) {
                    let tip = (
                        p.pos[0] + 0.5 * f.length * th.cos(),
                        p.pos[1] + 0.5 * f.length * th.sin(),
                    );
                    chart.draw_series(std::iter::once(PathElement::new(
                        vec![(p.pos[0], p.pos[1]), tip],
                        t.color.mix(0.9 * alpha).stroke_width(1),
                    )))?;
                }
            }
        }
        for t in &self.tracks {
            let style = line_style(t.color, t.line);
            for seg in finite_segments(&t.points) {
                match t.line {
                    LineKind::Dashed => {
                        chart.draw_series(DashedLineSeries::new(seg, 10, 6, style))?;
                    }
                    _ => {
                        chart.draw_series(LineSeries::new(seg, style))?;
                    }
                }
            }
        }
        for t in &self.tracks {
            let alpha = if t.line == LineKind::Faint { 0.5 } else { 1.0 };
            let first = t.points.first().filter(|p| finite(**p));
            if let (true, Some(p)) = (t.start_marker, first) {
                chart.draw_series(std::iter::once(Circle::new(
                    (p[0], p[1]),
                    6,
                    WHITE.filled(),
                )))?;
                chart.draw_series(std::iter::once(Circle::new(
                    (p[0], p[1]),
                    6,
                    t.color.mix(alpha).stroke_width(2),
                )))?;
            }
            if let Some(g) = t.goal.filter(|g| finite(*g)) {
                chart.draw_series(std::iter::once(Cross::new(
                    (g[0], g[1]),
                    7,
                    t.color.mix(alpha).stroke_width(3),
                )))?;
            }
        }
        draw_legend(&legend, self)
    }
}

fn scene_chart_builder<'a, 'b, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
) -> ChartBuilder<'a, 'b, DB> {
    let mut b = ChartBuilder::on(area);
    b.margin(15).x_label_area_size(50).y_label_area_size(65);
    b
}

const LEGEND_TEXT: i32 = 50;

/// Width of the legend panel: enough for its longest line.
fn legend_width<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    scene: &Scene,
) -> Result<i32, DrawingAreaErrorKind<DB::ErrorType>> {
    let text = TextStyle::from((FONT, 16));
    let mut w = 110;
    for label in scene
        .tracks
        .iter()
        .filter_map(|t| t.label.as_deref())
        .chain(scene.legend_title.as_deref())
    {
        w = w.max(area.estimate_text_size(label, &text)?.0 as i32);
    }
    if let Some(note) = &scene.footprint_note {
        w = w.max(
            area.estimate_text_size(note, &TextStyle::from((FONT, 13)))?
                .0 as i32,
        );
    }
    Ok(LEGEND_TEXT + w + 20)
}

/// The legend panel: an optional heading, one row per labelled track, then the marker and
/// shape keys.
fn draw_legend<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, scene: &Scene) -> DrawResult<DB> {
    let text = TextStyle::from((FONT, 16)).pos(Pos::new(HPos::Left, VPos::Center));
    let (x0, x1, tx) = (8, 40, LEGEND_TEXT);
    let mut y = 40;
    if let Some(heading) = &scene.legend_title {
        area.draw(&Text::new(heading.clone(), (x0, y), text.clone()))?;
        y += ROW + 4;
    }
    let mut keys: Vec<(&str, Option<String>)> = vec![("start", None), ("goal", None)];
    if !scene.obstacles.is_empty() {
        keys.push(("obstacle", None));
    }
    if scene
        .tracks
        .iter()
        .any(|t| t.footprint.is_some() && !t.poses.is_empty())
    {
        keys.push(("footprint", scene.footprint_note.clone()));
    }
    let (_, h) = area.dim_in_pixel();
    let key_rows = keys.len() as i32 + keys.iter().filter(|k| k.1.is_some()).count() as i32;
    let capacity = ((h as i32 - y - ROW * (key_rows + 2)) / ROW).max(1) as usize;
    let labelled: Vec<&Track> = scene.tracks.iter().filter(|t| t.label.is_some()).collect();
    let shown = if labelled.len() > capacity {
        capacity - 1
    } else {
        labelled.len()
    };
    for t in &labelled[..shown] {
        let style = line_style(t.color, t.line);
        if t.line == LineKind::Dashed {
            area.draw(&DashedPathElement::new(vec![(x0, y), (x1, y)], 8, 5, style))?;
        } else {
            area.draw(&PathElement::new(vec![(x0, y), (x1, y)], style))?;
        }
        area.draw(&Text::new(
            t.label.clone().unwrap_or_default(),
            (tx, y),
            text.clone(),
        ))?;
        y += ROW;
    }
    if shown < labelled.len() {
        area.draw(&Text::new(
            format!("… and {} more", labelled.len() - shown),
            (tx, y),
            text.clone(),
        ))?;
        y += ROW;
    }
    y += ROW / 2;
    let black = RGBColor(60, 60, 60);
    let xm = (x0 + x1) / 2;
    for (key, note) in keys {
        match key {
            "start" => {
                area.draw(&Circle::new((xm, y), 6, WHITE.filled()))?;
                area.draw(&Circle::new((xm, y), 6, black.stroke_width(2)))?;
            }
            "goal" => area.draw(&Cross::new((xm, y), 7, black.stroke_width(3)))?,
            "obstacle" => {
                area.draw(&Circle::new((xm, y), 9, OBSTACLE_FILL.filled()))?;
                area.draw(&Circle::new((xm, y), 9, OBSTACLE_EDGE.stroke_width(1)))?;
            }
            _ => {
                area.draw(&Rectangle::new(
                    [(xm - 11, y - 7), (xm + 11, y + 7)],
                    black.mix(0.2).filled(),
                ))?;
                area.draw(&Rectangle::new(
                    [(xm - 11, y - 7), (xm + 11, y + 7)],
                    black.stroke_width(1),
                ))?;
            }
        }
        area.draw(&Text::new(key.to_string(), (tx, y), text.clone()))?;
        y += ROW;
        if let Some(note) = note {
            let small = TextStyle::from((FONT, 13)).pos(Pos::new(HPos::Left, VPos::Center));
            area.draw(&Text::new(note, (tx, y - 4), small))?;
            y += ROW;
        }
    }
    Ok(())
}

#[allow(dead_code)] // used by the learning commands
struct LossFigure<'a> {
    series: &'a [(String, Vec<f64>)],
    title: &'a str,
}

impl Figure for LossFigure<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        let positive = || {
            self.series
                .iter()
                .flat_map(|(_, v)| v.iter().copied())
                .filter(|v| v.is_finite() && *v > 0.0)
        };
        let lo = positive().fold(f64::INFINITY, f64::min);
        let hi = positive().fold(f64::NEG_INFINITY, f64::max);
        let (lo, hi) = if lo <= hi {
            (lo / 1.5, hi * 1.5)
        } else {
            (1e-6, 1.0)
        };
        let n = self.series.iter().map(|(_, v)| v.len()).max().unwrap_or(0);
        let xmax = (n.max(2) - 1) as f64;
        let mut chart = ChartBuilder::on(root)
            .caption(self.title, (FONT, 26))
            .margin(15)
            .x_label_area_size(50)
            .y_label_area_size(80)
            .build_cartesian_2d(0.0..xmax, (lo..hi).log_scale())?;
        chart
            .configure_mesh()
            .x_desc("iteration")
            .y_desc("loss")
            .axis_desc_style((FONT, 18))
            .label_style((FONT, 15))
            .x_label_formatter(&|v| format!("{v:.0}"))
            .y_label_formatter(&|v| format!("{v:.0e}"))
            .light_line_style(RGBColor(238, 238, 238))
            .bold_line_style(RGBColor(215, 215, 215))
            .draw()?;
        let mut k = 0;
        for (label, values) in self.series {
            let total = label == "total";
            let style = if total {
                BLACK.stroke_width(3)
            } else {
                k += 1;
                color(k - 1).stroke_width(2)
            };
            // Split at non-positive or non-finite values so that they leave gaps.
            let mut segments: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
            for (i, &v) in values.iter().enumerate() {
                if v.is_finite() && v > 0.0 {
                    segments.last_mut().expect("non-empty").push((i as f64, v));
                } else if !segments.last().expect("non-empty").is_empty() {
                    segments.push(Vec::new());
                }
            }
            for (s, seg) in segments.into_iter().enumerate() {
                let series = if seg.len() == 1 {
                    chart
                        .draw_series(seg.into_iter().map(|p| Circle::new(p, 2, style.filled())))?;
                    if s > 0 {
                        continue;
                    }
                    None
                } else {
                    Some(chart.draw_series(LineSeries::new(seg, style))?)
                };
                if s == 0 {
                    if let Some(a) = series {
                        a.label(label.as_str()).legend(move |(x, y)| {
                            PathElement::new(vec![(x, y), (x + 24, y)], style)
                        });
                    }
                }
            }
        }
        chart
            .configure_series_labels()
            .label_font((FONT, 16))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(180, 180, 180))
            .position(SeriesLabelPosition::UpperRight)
            .draw()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_ticks_are_1_2_5() {
        assert_eq!(log_ticks(0.015, 0.6), vec![0.02, 0.05, 0.1, 0.2, 0.5]);
        assert_eq!(log_ticks(1.5, 4.5).len(), 3);
    }

    #[test]
    fn short_numbers() {
        assert_eq!(short_number(3.0), "3");
        assert_eq!(short_number(0.02), "0.02");
        assert_eq!(short_number(0.125), "0.125");
        assert_eq!(short_number(48.0), "48");
        assert_eq!(short_number(2e-5), "2e-5");
    }

    #[test]
    fn footprint_steps_cover_start_thirds_and_end() {
        assert_eq!(footprint_steps(30), vec![0, 10, 20, 30]);
        assert_eq!(footprint_steps(1), vec![0, 1]);
        assert_eq!(footprint_steps(2), vec![0, 1, 2]);
    }

    #[test]
    fn equal_aspect_has_equal_scales() {
        let (x, y) = equal_aspect([0.0, 4.0, 0.0, 1.0], 800, 600);
        let sx = (x.end - x.start) / 800.0;
        let sy = (y.end - y.start) / 600.0;
        assert!((sx - sy).abs() < 1e-12);
        assert!(x.start < 0.0 && x.end > 4.0 && y.start < 0.0 && y.end > 1.0);
    }

    #[test]
    fn non_finite_points_leave_gaps_and_do_not_panic() {
        let pts = [
            [0.0, 0.0],
            [1.0, 1.0],
            [f64::NAN, 0.0],
            [2.0, f64::INFINITY],
            [3.0, 3.0],
        ];
        assert_eq!(
            finite_segments(&pts),
            vec![vec![(0.0, 0.0), (1.0, 1.0)], vec![(3.0, 3.0)]]
        );
        let track = Track {
            label: Some("broken".into()),
            color: color(0),
            line: LineKind::Solid,
            points: pts.to_vec(),
            start_marker: true,
            goal: Some([f64::NAN, 1.0]),
            footprint: Some(Footprint {
                length: 0.2,
                width: 0.1,
            }),
            poses: vec![Pose {
                pos: [f64::NAN, 0.0],
                heading: Some(f64::NAN),
            }],
        };
        let dir = std::env::temp_dir().join(format!("d3g-plot-nan-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for scene in [
            Scene {
                tracks: vec![track],
                ..Default::default()
            },
            Scene::default(),
        ] {
            plot_trajectories(&dir.join("nan.svg"), &scene).unwrap();
        }
        plot_loss(
            &dir.join("loss.svg"),
            &[("x".into(), vec![f64::NAN, 0.0])],
            "empty",
        )
        .unwrap();
        plot_loss(&dir.join("loss.svg"), &[], "none").unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn rectangle_footprint_is_rotated() {
        let f = Footprint {
            length: 2.0,
            width: 1.0,
        };
        let pts = footprint_outline(
            f,
            Pose {
                pos: [0.0, 0.0],
                heading: Some(std::f64::consts::FRAC_PI_2),
            },
        );
        // The front-left corner (1, 0.5) rotated by 90° is (-0.5, 1).
        assert!((pts[0].0 + 0.5).abs() < 1e-12 && (pts[0].1 - 1.0).abs() < 1e-12);
    }
}
