//! Distances between two robots' footprints, as rectangles turned by their headings (a
//! circle of the footprint's radius for a model without heading): what "collision" and
//! "clearance" mean in a drive's records. Circles around the rectangles would call two
//! TurtleBots side by side 2 cm apart a collision.

use crate::game::Robot;

/// A footprint in the plane: its four corners, counter-clockwise, or a circle.
enum Shape {
    Rect([[f64; 2]; 4]),
    Circle([f64; 2], f64),
}

fn shape(robot: &Robot, x: &[f64]) -> Shape {
    let p = robot.model.kin_f64(x).pos;
    let f = robot.model.footprint();
    match robot.model.heading(x) {
        Some(h) => {
            let (s, c) = h.sin_cos();
            let (l, w) = (f.length / 2.0, f.width / 2.0);
            let corner = |a: f64, b: f64| [p[0] + a * c - b * s, p[1] + a * s + b * c];
            Shape::Rect([corner(l, w), corner(-l, w), corner(-l, -w), corner(l, -w)])
        }
        None => Shape::Circle(p, f.radius()),
    }
}

/// The gap between robot `a` at state `xa` and robot `b` at `xb` (m): the distance
/// between their footprints, or minus the depth of their overlap.
pub fn gap(a: &Robot, xa: &[f64], b: &Robot, xb: &[f64]) -> f64 {
    match (shape(a, xa), shape(b, xb)) {
        (Shape::Rect(p), Shape::Rect(q)) => rect_gap(&p, &q),
        (Shape::Circle(c, r), Shape::Rect(q)) | (Shape::Rect(q), Shape::Circle(c, r)) => {
            point_polygon_distance(c, &q) - r
        }
        (Shape::Circle(c, r), Shape::Circle(d, s)) => (c[0] - d[0]).hypot(c[1] - d[1]) - r - s,
    }
}

fn sub(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

fn dot(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

/// Distance between convex polygons, or minus their penetration depth (the smallest
/// overlap of their projections on the edge normals: separating-axis theorem).
fn rect_gap(p: &[[f64; 2]; 4], q: &[[f64; 2]; 4]) -> f64 {
    let mut depth = f64::INFINITY;
    for poly in [p, q] {
        for k in 0..4 {
            let e = sub(poly[(k + 1) % 4], poly[k]);
            let len = e[0].hypot(e[1]);
            let n = [-e[1] / len, e[0] / len];
            let range = |v: &[[f64; 2]; 4]| {
                v.iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &c| {
                        let d = dot(c, n);
                        (lo.min(d), hi.max(d))
                    })
            };
            let ((a0, a1), (b0, b1)) = (range(p), range(q));
            let overlap = a1.min(b1) - a0.max(b0);
            if overlap <= 0.0 {
                // Separated: the distance is that of a corner to the other's edges.
                let d = p
                    .iter()
                    .map(|&c| point_polygon_distance(c, q))
                    .chain(q.iter().map(|&c| point_polygon_distance(c, p)))
                    .fold(f64::INFINITY, f64::min);
                return d;
            }
            depth = depth.min(overlap);
        }
    }
    -depth
}

/// Distance from `c` to the boundary of polygon `q` (0 inside is not needed: callers use
/// it for separated shapes, or for a circle whose centre is outside).
fn point_polygon_distance(c: [f64; 2], q: &[[f64; 2]; 4]) -> f64 {
    (0..4)
        .map(|k| {
            let (a, b) = (q[k], q[(k + 1) % 4]);
            let e = sub(b, a);
            let t = (dot(sub(c, a), e) / dot(e, e)).clamp(0.0, 1.0);
            let foot = [a[0] + t * e[0], a[1] + t * e[1]];
            (c[0] - foot[0]).hypot(c[1] - foot[1])
        })
        .fold(f64::INFINITY, f64::min)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::builtin;

    fn burger() -> Robot {
        Robot::new(builtin("burger").unwrap(), vec![0.0; 4], [0.0, 0.0])
    }

    #[test]
    fn rectangles_side_by_side_apart_and_overlapping() {
        let r = burger();
        // Burger: 0.138 long, 0.178 wide. Side by side (both heading +x), centres 0.2 m
        // apart in y: gap 0.2 − 0.178 = 0.022.
        let g = gap(&r, &[0.0, 0.0, 0.0, 0.0], &r, &[0.0, 0.2, 0.0, 0.0]);
        assert!((g - 0.022).abs() < 1e-12, "{g}");
        // Nose to nose 0.1 m apart: overlap 0.138 − 0.1 = 0.038.
        let g = gap(&r, &[0.0, 0.0, 0.0, 0.0], &r, &[0.1, 0.0, 0.0, 0.0]);
        assert!((g + 0.038).abs() < 1e-12, "{g}");
        // Corner to corner along the diagonal, one turned 90°: distance by a corner.
        let g = gap(
            &r,
            &[0.0, 0.0, 0.0, 0.0],
            &r,
            &[1.0, 1.0, std::f64::consts::FRAC_PI_2, 0.0],
        );
        let expect = ((1.0 - 0.069 - 0.089f64).powi(2) + (1.0 - 0.089 - 0.069f64).powi(2)).sqrt();
        assert!((g - expect).abs() < 1e-12, "{g} vs {expect}");
    }
}
