//! NumPy: one `.npy` array `(D, m, T+1, n+mu)` (homogeneous games), or an `.npz` archive
//! of `states`, `controls` and `x0` (padded with NaN for heterogeneous games).

use crate::plural;
use d3g::demo::Demo;
use d3g::{Game, Trajectory};
use std::io::Cursor;

/// Dimensions `(n, mu)` of a homogeneous game (every robot's model has the same state and
/// control names), or a message naming the first robot that differs.
pub(crate) fn homogeneous(game: &Game) -> Result<(usize, usize), String> {
    let first = game.robots.first().ok_or("the game has no robots")?;
    fn names(r: &d3g::Robot) -> (&[&'static str], &[&'static str]) {
        (r.model.state_names(), r.model.control_names())
    }
    match game.robots.iter().position(|r| names(r) != names(first)) {
        None => Ok((first.n(), first.m())),
        Some(i) => {
            let r = &game.robots[i];
            Err(format!(
                "the .npy layout is for homogeneous games only (one state and control layout \
                 for every robot), but robot 0 (`{}`) has states {} and controls {}, robot {i} \
                 (`{}`) has states {} and controls {}; use .npz (padded with NaN), .csv or .json \
                 for this heterogeneous game",
                first.model.name(),
                first.model.state_names().join(","),
                first.model.control_names().join(","),
                r.model.name(),
                r.model.state_names().join(","),
                r.model.control_names().join(",")
            ))
        }
    }
}

pub(crate) fn max_dims(game: &Game) -> (usize, usize) {
    let n = game.robots.iter().map(|r| r.n()).max().unwrap_or(0);
    let mu = game.robots.iter().map(|r| r.m()).max().unwrap_or(0);
    (n, mu)
}

pub(crate) fn npy_to(
    out: &mut impl std::io::Write,
    shape: &[u64],
    data: &[f64],
) -> std::io::Result<()> {
    use npyz::WriterBuilder;
    let mut w = npyz::WriteOptions::new()
        .default_dtype()
        .shape(shape)
        .writer(out)
        .begin_nd()?;
    w.extend(data.iter().copied())?;
    w.finish()
}

pub(crate) fn npy_bytes(game: &Game, demos: &[Demo]) -> Result<Vec<u8>, String> {
    let (n, mu) = homogeneous(game)?;
    let (m, horizon) = (game.robots.len(), game.horizon);
    let mut data = Vec::with_capacity(demos.len() * m * (horizon + 1) * (n + mu));
    for demo in demos {
        for i in 0..m {
            for t in 0..=horizon {
                data.extend_from_slice(&demo.robots[i].states[t]);
                match demo.robots[i].controls.get(t) {
                    Some(u) => data.extend_from_slice(u),
                    None => data.extend(std::iter::repeat_n(f64::NAN, mu)),
                }
            }
        }
    }
    let shape = [demos.len(), m, horizon + 1, n + mu].map(|s| s as u64);
    let mut out = Vec::new();
    npy_to(&mut out, &shape, &data).map_err(|e| e.to_string())?;
    Ok(out)
}

pub(crate) fn npz_bytes(game: &Game, demos: &[Demo]) -> Result<Vec<u8>, String> {
    npz_write(game, demos).map_err(|e| e.to_string())
}

fn npz_write(game: &Game, demos: &[Demo]) -> std::io::Result<Vec<u8>> {
    let (n, mu) = max_dims(game);
    let (m, horizon, dn) = (game.robots.len(), game.horizon, demos.len());
    let pad = |v: &[f64], width: usize, out: &mut Vec<f64>| {
        out.extend_from_slice(v);
        out.extend(std::iter::repeat_n(f64::NAN, width - v.len()));
    };
    let (mut states, mut controls, mut x0) = (Vec::new(), Vec::new(), Vec::new());
    for demo in demos {
        for i in 0..m {
            let tr = &demo.robots[i];
            for x in &tr.states {
                pad(x, n, &mut states);
            }
            for u in &tr.controls {
                pad(u, mu, &mut controls);
            }
            pad(&tr.states[0], n, &mut x0);
        }
    }
    let mut npz = npyz::npz::NpzWriter::new(Cursor::new(Vec::new()));
    let options = npyz::zip::write::FileOptions::default()
        .compression_method(npyz::zip::CompressionMethod::Stored);
    let arrays: [(&str, Vec<usize>, &[f64]); 3] = [
        ("states", vec![dn, m, horizon + 1, n], &states),
        ("controls", vec![dn, m, horizon, mu], &controls),
        ("x0", vec![dn, m, n], &x0),
    ];
    for (name, shape, data) in arrays {
        use npyz::WriterBuilder;
        let shape: Vec<u64> = shape.iter().map(|&s| s as u64).collect();
        let mut w = npz
            .array::<f64>(name, options)?
            .default_dtype()
            .shape(&shape)
            .begin_nd()?;
        w.extend(data.iter().copied())?;
        w.finish()?;
    }
    let cursor = npz.zip_writer().finish()?;
    Ok(cursor.into_inner())
}

pub(crate) fn shape_text(shape: &[u64]) -> String {
    let parts: Vec<String> = shape.iter().map(u64::to_string).collect();
    if parts.len() == 1 {
        format!("({},)", parts[0])
    } else {
        format!("({})", parts.join(", "))
    }
}

/// Reads one float64 array into C order, checking its shape against `expected` (one entry
/// per axis: `Some(len)` or `None` for any) with the axes' names for messages.
pub(crate) fn npy_array<R: std::io::Read>(
    npy: npyz::NpyFile<R>,
    name: &str,
    axes: &[(&str, Option<u64>, String)],
) -> Result<(Vec<u64>, Vec<f64>), String> {
    let shape = npy.shape().to_vec();
    let expected: Vec<String> = axes
        .iter()
        .map(|(a, len, _)| len.map_or_else(|| a.to_string(), |l| l.to_string()))
        .collect();
    let expected = format!("({})", expected.join(", "));
    if shape.len() != axes.len() {
        return Err(format!(
            "array `{name}` has {} axes, shape {}; expected {} axes, shape {expected} ({})",
            shape.len(),
            shape_text(&shape),
            axes.len(),
            axes.iter().map(|a| a.0).collect::<Vec<_>>().join(", ")
        ));
    }
    for (k, ((axis, len, why), &got)) in axes.iter().zip(&shape).enumerate() {
        if let Some(len) = len {
            if got != *len {
                return Err(format!(
                    "array `{name}` has shape {}; axis {k} ({axis}) is {got}, expected {len} ({why})",
                    shape_text(&shape)
                ));
            }
        }
    }
    if shape[0] == 0 {
        return Err(format!(
            "array `{name}` has no demonstrations (shape {})",
            shape_text(&shape)
        ));
    }
    let elements = shape.iter().try_fold(1u64, |a, &b| a.checked_mul(b));
    let Some(elements) = elements.filter(|&e| e <= isize::MAX as u64 / 8) else {
        return Err(format!(
            "array `{name}` has shape {}, too large to be read",
            shape_text(&shape)
        ));
    };
    let dtype = npy.dtype().descr();
    let order = npy.order();
    let reader = npy
        .data::<f64>()
        .map_err(|_| format!("array `{name}` has dtype {dtype}; expected float64 ('<f8')"))?;
    let data: Vec<f64> = reader.collect::<std::io::Result<_>>().map_err(|e| {
        format!("array `{name}`: cannot read the data ({e}); is the file truncated?")
    })?;
    if data.len() as u64 != elements {
        return Err(format!(
            "array `{name}` has {} numbers, its shape {} needs {elements}; is the file truncated?",
            data.len(),
            shape_text(&shape)
        ));
    }
    let data = if order == npyz::Order::Fortran {
        fortran_to_c(&data, &shape)
    } else {
        data
    };
    Ok((shape, data))
}

/// Reorders Fortran-order (column-major) data of `shape` into C (row-major) order.
pub(crate) fn fortran_to_c(data: &[f64], shape: &[u64]) -> Vec<f64> {
    let dims: Vec<usize> = shape.iter().map(|&s| s as usize).collect();
    let mut out = vec![0.0; data.len()];
    let mut idx = vec![0usize; dims.len()];
    for v in out.iter_mut() {
        // `idx` runs through C order; its Fortran offset has the first axis fastest.
        let mut off = 0;
        let mut stride = 1;
        for (k, &d) in dims.iter().enumerate() {
            off += idx[k] * stride;
            stride *= d;
        }
        *v = data[off];
        for k in (0..dims.len()).rev() {
            idx[k] += 1;
            if idx[k] < dims[k] {
                break;
            }
            idx[k] = 0;
        }
    }
    out
}

pub(crate) fn robots_axis(m: usize) -> (&'static str, Option<u64>, String) {
    (
        "robots",
        Some(m as u64),
        format!("the scenario has {}", plural(m, "robot", "robots")),
    )
}

/// Element `[d, i, t, k]` of a 4-axis C-order array of shape `s` (checked by the caller).
pub(crate) fn at(data: &[f64], s: &[u64], d: usize, i: usize, t: usize, k: usize) -> f64 {
    let idx = ((d as u64 * s[1] + i as u64) * s[2] + t as u64) * s[3] + k as u64;
    data[idx as usize]
}

pub(crate) fn element_value(
    name: &str,
    v: f64,
    idx: &str,
    what: String,
    must_be_nan: Option<&str>,
) -> Result<Option<f64>, String> {
    match must_be_nan {
        Some(why) if !v.is_nan() => Err(format!(
            "array `{name}`, element {idx} ({what}) is {v}; expected NaN: {why}"
        )),
        Some(_) => Ok(None),
        None if !v.is_finite() => Err(format!(
            "array `{name}`, element {idx} ({what}) is {v}; expected a finite number"
        )),
        None => Ok(Some(v)),
    }
}

pub(crate) fn read_npy(bytes: &[u8], game: &Game) -> Result<Vec<Demo>, String> {
    let (n, mu) = homogeneous(game)?;
    let (m, horizon) = (game.robots.len(), game.horizon);
    let npy = npyz::NpyFile::new(bytes).map_err(|e| format!("not a NumPy .npy file: {e}"))?;
    let names = game.robots[0].model.state_names();
    let cnames = game.robots[0].model.control_names();
    let axes = [
        ("D", None, String::new()),
        robots_axis(m),
        (
            "T+1",
            Some(horizon as u64 + 1),
            format!("t = 0..={horizon}, the scenario's horizon T = {horizon}"),
        ),
        (
            "n+mu",
            Some((n + mu) as u64),
            format!(
                "states {} then controls {}",
                names.join(", "),
                cnames.join(", ")
            ),
        ),
    ];
    let (shape, data) = npy_array(npy, "demos", &axes)?;
    let mut demos = Vec::new();
    for d in 0..shape[0] as usize {
        let mut demo = Demo {
            robots: vec![
                Trajectory {
                    states: Vec::with_capacity(horizon + 1),
                    controls: Vec::with_capacity(horizon),
                };
                m
            ],
        };
        for i in 0..m {
            for t in 0..=horizon {
                let mut x = Vec::with_capacity(n);
                let mut u = Vec::with_capacity(mu);
                for k in 0..n + mu {
                    let idx = format!("[{d}, {i}, {t}, {k}]");
                    let (what, nan) = if k < n {
                        (
                            format!("demo {d}, robot {i}, t = {t}, state `{}`", names[k]),
                            None,
                        )
                    } else {
                        let what =
                            format!("demo {d}, robot {i}, t = {t}, control `{}`", cnames[k - n]);
                        (
                            what,
                            (t == horizon).then_some("there is no control at the last step t = T"),
                        )
                    };
                    if let Some(v) =
                        element_value("demos", at(&data, &shape, d, i, t, k), &idx, what, nan)?
                    {
                        if k < n {
                            x.push(v);
                        } else {
                            u.push(v);
                        }
                    }
                }
                demo.robots[i].states.push(x);
                if t < horizon {
                    demo.robots[i].controls.push(u);
                }
            }
        }
        demos.push(demo);
    }
    Ok(demos)
}

pub(crate) fn read_npz(bytes: &[u8], game: &Game) -> Result<Vec<Demo>, String> {
    let (n, mu) = max_dims(game);
    let (m, horizon) = (game.robots.len(), game.horizon);
    let mut npz = npyz::npz::NpzArchive::new(Cursor::new(bytes))
        .map_err(|e| format!("not a NumPy .npz (zip) file: {e}"))?;
    let padded = if game.robots.iter().any(|r| r.n() != n || r.m() != mu) {
        ", padded with NaN for robots with fewer"
    } else {
        ""
    };
    let mut get = |name: &str, axes: &[(&str, Option<u64>, String)]| match npz.by_name(name) {
        Ok(Some(npy)) => npy_array(npy, name, axes).map(Some),
        Ok(None) => Ok(None),
        Err(e) => Err(format!("array `{name}`: {e}")),
    };
    let states_axes = [
        ("D", None, String::new()),
        robots_axis(m),
        (
            "T+1",
            Some(horizon as u64 + 1),
            format!("t = 0..={horizon}, the scenario's horizon T = {horizon}"),
        ),
        (
            "n",
            Some(n as u64),
            format!("the largest state dimension{padded}"),
        ),
    ];
    let (sshape, sdata) =
        get("states", &states_axes)?.ok_or("missing array `states` (shape (D, m, T+1, n))")?;
    let dn = sshape[0];
    let controls_axes = [
        ("D", Some(dn), "as in `states`".to_string()),
        robots_axis(m),
        (
            "T",
            Some(horizon as u64),
            format!(
                "t = 0..={}, the scenario's horizon T = {horizon}",
                horizon.saturating_sub(1)
            ),
        ),
        (
            "mu",
            Some(mu as u64),
            format!("the largest control dimension{padded}"),
        ),
    ];
    let (cshape, cdata) =
        get("controls", &controls_axes)?.ok_or("missing array `controls` (shape (D, m, T, mu))")?;
    let x0_axes = [
        ("D", Some(dn), "as in `states`".to_string()),
        robots_axis(m),
        (
            "n",
            Some(n as u64),
            format!("the largest state dimension{padded}"),
        ),
    ];
    let x0 = get("x0", &x0_axes)?;
    let mut demos = Vec::new();
    for d in 0..dn as usize {
        let mut demo = Demo {
            robots: vec![
                Trajectory {
                    states: Vec::with_capacity(horizon + 1),
                    controls: Vec::with_capacity(horizon),
                };
                m
            ],
        };
        for (i, robot) in game.robots.iter().enumerate() {
            let (sn, cn) = (robot.model.state_names(), robot.model.control_names());
            for t in 0..=horizon {
                let mut x = Vec::with_capacity(sn.len());
                for k in 0..n {
                    let what = match sn.get(k) {
                        Some(s) => format!("demo {d}, robot {i}, t = {t}, state `{s}`"),
                        None => format!("demo {d}, robot {i}, t = {t}, padding"),
                    };
                    let nan = (k >= sn.len()).then_some("robot's model has fewer states");
                    let idx = format!("[{d}, {i}, {t}, {k}]");
                    if let Some(v) =
                        element_value("states", at(&sdata, &sshape, d, i, t, k), &idx, what, nan)?
                    {
                        x.push(v);
                    }
                }
                if let Some((xs, xd)) = &x0 {
                    if t == 0 {
                        let s: Vec<usize> = xs.iter().map(|&v| v as usize).collect();
                        for (k, &xk) in x.iter().enumerate() {
                            let v = xd[(d * s[1] + i) * s[2] + k];
                            if v != xk {
                                return Err(format!(
                                    "array `x0`, element [{d}, {i}, {k}] is {v} but `states`[{d}, {i}, 0, {k}] is {xk}; expected x0 = states[:, :, 0, :]"
                                ));
                            }
                        }
                    }
                }
                demo.robots[i].states.push(x);
            }
            for t in 0..horizon {
                let mut u = Vec::with_capacity(cn.len());
                for k in 0..mu {
                    let what = match cn.get(k) {
                        Some(c) => format!("demo {d}, robot {i}, t = {t}, control `{c}`"),
                        None => format!("demo {d}, robot {i}, t = {t}, padding"),
                    };
                    let nan = (k >= cn.len()).then_some("robot's model has fewer controls");
                    let idx = format!("[{d}, {i}, {t}, {k}]");
                    if let Some(v) =
                        element_value("controls", at(&cdata, &cshape, d, i, t, k), &idx, what, nan)?
                    {
                        u.push(v);
                    }
                }
                demo.robots[i].controls.push(u);
            }
        }
        demos.push(demo);
    }
    Ok(demos)
}
