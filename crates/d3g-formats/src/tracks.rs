//! Pedestrian track files in the ETH/UCY format: one line per person per annotated frame,
//! `frame person x y` separated by tabs or spaces, positions in metres, lines grouped by
//! frame in increasing order. Empty lines and lines starting with `#` are skipped.
//! Every error names the file, the line and what was expected.

use d3g::tracks::{Frame, Tracks};
use std::path::Path;

/// Why a track file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum TrackError {
    /// The file could not be read.
    #[error("cannot read track file `{file}`")]
    Read {
        /// The file.
        file: String,
        /// The operating system's reason.
        #[source]
        source: std::io::Error,
    },
    /// A line is not what the format expects.
    #[error("{file}, line {line}: {message}")]
    Line {
        /// The file.
        file: String,
        /// Line number (from 1).
        line: usize,
        /// What was wrong and what was expected.
        message: String,
    },
    /// The file holds no track line.
    #[error("{0}: no tracks (expected lines `frame person x y`)")]
    Empty(String),
}

/// Reads and parses a track file.
pub fn read_tracks(path: &Path) -> Result<Tracks, TrackError> {
    let file = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| TrackError::Read {
        file: file.clone(),
        source,
    })?;
    let text = String::from_utf8(bytes).map_err(|e| {
        let line = 1 + e.as_bytes()[..e.utf8_error().valid_up_to()]
            .iter()
            .filter(|&&b| b == b'\n')
            .count();
        TrackError::Line {
            file: file.clone(),
            line,
            message: "is not UTF-8 text (a binary or damaged file?)".into(),
        }
    })?;
    parse_tracks(&file, &text)
}

/// An integer column: plain integers, or numbers with a zero fraction (`780.0`).
fn integer(s: &str) -> Option<i64> {
    if let Ok(v) = s.parse::<i64>() {
        return Some(v);
    }
    let f: f64 = s.parse().ok()?;
    (f.is_finite() && f.fract() == 0.0 && f.abs() < 9e15).then_some(f as i64)
}

/// Parses the text of a track file named `file` (the name is only for messages).
pub fn parse_tracks(file: &str, text: &str) -> Result<Tracks, TrackError> {
    let err = |line: usize, message: String| TrackError::Line {
        file: file.to_string(),
        line,
        message,
    };
    let mut frames: Vec<Frame> = Vec::new();
    let mut first_line_of_frame = 0;
    for (k, raw) in text.lines().enumerate() {
        let line = k + 1;
        let content = raw.trim();
        if content.is_empty() || content.starts_with('#') {
            continue;
        }
        let cols: Vec<&str> = content.split_whitespace().collect();
        if cols.len() != 4 {
            return Err(err(
                line,
                format!(
                    "has {} column(s), expected 4: frame person x y (a truncated line?)",
                    cols.len()
                ),
            ));
        }
        let frame = integer(cols[0])
            .ok_or_else(|| err(line, format!("frame `{}` is not an integer", cols[0])))?;
        let person = integer(cols[1]).filter(|&p| p >= 0).ok_or_else(|| {
            err(
                line,
                format!("person `{}` is not a non-negative integer", cols[1]),
            )
        })? as u64;
        let mut pos = [0.0; 2];
        for (c, name) in [(2, "x"), (3, "y")] {
            pos[c - 2] = cols[c]
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    err(
                        line,
                        format!("{name} `{}` is not a finite number (metres)", cols[c]),
                    )
                })?;
        }
        match frames.last_mut() {
            Some(f) if f.frame == frame => {
                if f.people.iter().any(|p| p.0 == person) {
                    return Err(err(
                        line,
                        format!(
                            "person {person} appears twice in frame {frame} (first on line \
                             {first_line_of_frame} or after)"
                        ),
                    ));
                }
                f.people.push((person, pos));
            }
            Some(f) if f.frame > frame => {
                return Err(err(
                    line,
                    format!(
                        "frame {frame} comes after frame {}: expected lines sorted by frame \
                         (non-decreasing)",
                        f.frame
                    ),
                ));
            }
            _ => {
                first_line_of_frame = line;
                frames.push(Frame {
                    frame,
                    people: vec![(person, pos)],
                });
            }
        }
    }
    if frames.is_empty() {
        return Err(TrackError::Empty(file.to_string()));
    }
    Ok(Tracks { frames })
}
