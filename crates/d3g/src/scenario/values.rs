//! Typed reads of `toml::Value`s that name the key path of anything they refuse.

use super::ScenarioError;
use toml::{Table, Value};

/// Result of a scenario read.
pub(super) type Res<T> = Result<T, ScenarioError>;

/// Where the text came from; every error names it.
#[derive(Clone, Copy)]
pub(super) struct Ctx<'a> {
    pub origin: &'a str,
}

impl Ctx<'_> {
    /// An error at `key`.
    pub fn error(&self, key: &str, message: impl Into<String>) -> ScenarioError {
        ScenarioError {
            origin: self.origin.to_string(),
            key: key.to_string(),
            message: message.into(),
        }
    }

    /// `Err` of [`Ctx::error`].
    pub fn err<T>(&self, key: &str, message: impl Into<String>) -> Res<T> {
        Err(self.error(key, message))
    }

    /// A TOML syntax error, with the line and column of its span.
    pub fn syntax(&self, text: &str, e: &toml::de::Error) -> ScenarioError {
        // One line: toml's message may span several ("invalid string\nexpected `\"`").
        let message = e
            .message()
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .collect::<Vec<_>>()
            .join("; ");
        let at = e
            .span()
            .map(|s| {
                let start = s.start.min(text.len());
                let before = text.get(..start).unwrap_or(text);
                let line = before.matches('\n').count() + 1;
                let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
                format!(" at line {line}, column {column}")
            })
            .unwrap_or_default();
        self.error("", format!("TOML syntax error{at}: {message}"))
    }
}

/// `path.key`, or `key` at the top level.
pub(super) fn join(path: &str, key: &str) -> String {
    if path.is_empty() {
        key.to_string()
    } else {
        format!("{path}.{key}")
    }
}

/// `path[i]`.
pub(super) fn index(path: &str, i: usize) -> String {
    format!("{path}[{i}]")
}

/// A number as messages print it (`1e-6`, `0.5`, `inf`).
pub(super) fn num(v: f64) -> String {
    format!("{v:?}")
}

/// A short description of a value for "got …" in messages.
pub(super) fn describe(v: &Value) -> String {
    match v {
        Value::String(s) => {
            let s: String = s.chars().take(40).collect();
            format!("the string {s:?}")
        }
        Value::Integer(i) => format!("the integer {i}"),
        Value::Float(f) => format!("the float {}", num(*f)),
        Value::Boolean(b) => format!("the boolean {b}"),
        Value::Datetime(d) => format!("the datetime {d}"),
        Value::Array(a) => format!("an array of {} element(s)", a.len()),
        Value::Table(_) => "a table".to_string(),
    }
}

/// Refuses a value of the wrong type.
pub(super) fn wrong_type<T>(ctx: &Ctx, key: &str, expected: &str, v: &Value) -> Res<T> {
    ctx.err(key, format!("expected {expected}, got {}", describe(v)))
}

/// A finite number (integers are accepted and converted).
pub(super) fn as_f64(ctx: &Ctx, key: &str, v: &Value) -> Res<f64> {
    let x = match v {
        Value::Float(f) => *f,
        Value::Integer(i) => *i as f64,
        _ => return wrong_type(ctx, key, "a number", v),
    };
    if !x.is_finite() {
        return ctx.err(key, format!("expected a finite number, got {}", num(x)));
    }
    Ok(x)
}

/// A bound: a finite number, or `-inf` for a lower / `inf` for an upper bound (unbounded).
pub(super) fn as_bound(ctx: &Ctx, key: &str, v: &Value, lower: bool) -> Res<f64> {
    match v {
        Value::Float(f) if lower && *f == f64::NEG_INFINITY => Ok(*f),
        Value::Float(f) if !lower && *f == f64::INFINITY => Ok(*f),
        Value::Float(f) if !f.is_finite() => ctx.err(
            key,
            format!(
                "expected a finite number or {} (unbounded), got {}",
                if lower { "-inf" } else { "inf" },
                num(*f)
            ),
        ),
        _ => as_f64(ctx, key, v),
    }
}

/// A positive finite number.
pub(super) fn as_positive(ctx: &Ctx, key: &str, v: &Value) -> Res<f64> {
    let x = as_f64(ctx, key, v)?;
    if x <= 0.0 {
        return ctx.err(key, format!("expected a positive number, got {}", num(x)));
    }
    Ok(x)
}

/// A non-negative finite number.
pub(super) fn as_nonnegative(ctx: &Ctx, key: &str, v: &Value) -> Res<f64> {
    let x = as_f64(ctx, key, v)?;
    if x < 0.0 {
        return ctx.err(key, format!("expected a number ≥ 0, got {}", num(x)));
    }
    Ok(x)
}

/// A non-negative integer.
pub(super) fn as_usize(ctx: &Ctx, key: &str, v: &Value) -> Res<usize> {
    match v {
        Value::Integer(i) => usize::try_from(*i)
            .map_err(|_| ctx.error(key, format!("expected a non-negative integer, got {i}"))),
        _ => wrong_type(ctx, key, "an integer", v),
    }
}

/// An integer of at least `min`.
pub(super) fn as_usize_min(ctx: &Ctx, key: &str, v: &Value, min: usize) -> Res<usize> {
    let n = as_usize(ctx, key, v);
    match n {
        Ok(n) if n >= min => Ok(n),
        Ok(n) => ctx.err(key, format!("expected an integer ≥ {min}, got {n}")),
        Err(_) if matches!(v, Value::Integer(_)) => ctx.err(
            key,
            format!("expected an integer ≥ {min}, got {}", describe(v)),
        ),
        Err(e) => Err(e),
    }
}

/// A boolean.
pub(super) fn as_bool(ctx: &Ctx, key: &str, v: &Value) -> Res<bool> {
    match v {
        Value::Boolean(b) => Ok(*b),
        _ => wrong_type(ctx, key, "true or false", v),
    }
}

/// A string.
pub(super) fn as_str<'a>(ctx: &Ctx, key: &str, v: &'a Value) -> Res<&'a str> {
    match v {
        Value::String(s) => Ok(s),
        _ => wrong_type(ctx, key, "a string", v),
    }
}

/// An array.
pub(super) fn as_array<'a>(ctx: &Ctx, key: &str, v: &'a Value, what: &str) -> Res<&'a [Value]> {
    match v {
        Value::Array(a) => Ok(a),
        _ => wrong_type(ctx, key, what, v),
    }
}

/// A table.
pub(super) fn as_table<'a>(ctx: &Ctx, key: &str, v: &'a Value, what: &str) -> Res<&'a Table> {
    match v {
        Value::Table(t) => Ok(t),
        _ => wrong_type(ctx, key, what, v),
    }
}

/// An array of finite numbers; `len` checks its length, `what` says what it is.
pub(super) fn as_numbers(
    ctx: &Ctx,
    key: &str,
    v: &Value,
    len: Option<usize>,
    what: &str,
) -> Res<Vec<f64>> {
    let expected = match len {
        Some(n) => format!("an array of {n} numbers ({what})"),
        None => format!("an array of numbers ({what})"),
    };
    let a = as_array(ctx, key, v, &expected)?;
    if let Some(n) = len {
        if a.len() != n {
            return ctx.err(
                key,
                format!("expected {expected}, got {} number(s)", a.len()),
            );
        }
    }
    a.iter()
        .enumerate()
        .map(|(k, x)| as_f64(ctx, &index(key, k), x))
        .collect()
}

/// A point `[x, y]`.
pub(super) fn as_vec2(ctx: &Ctx, key: &str, v: &Value) -> Res<[f64; 2]> {
    let p = as_numbers(ctx, key, v, Some(2), "[x, y] in metres")?;
    Ok([p[0], p[1]])
}

/// A table being read, with its key path.
#[derive(Clone, Copy)]
pub(super) struct Tab<'a> {
    pub ctx: &'a Ctx<'a>,
    pub path: &'a str,
    pub table: &'a Table,
}

impl<'a> Tab<'a> {
    /// The key path of `k` in this table.
    pub fn key(&self, k: &str) -> String {
        join(self.path, k)
    }

    /// Refuses keys outside `allowed`; `context` (e.g. ` for term "goal"`) goes in the message.
    pub fn check_keys(&self, allowed: &[&str], context: &str) -> Res<()> {
        for k in self.table.keys() {
            if !allowed.contains(&k.as_str()) {
                return self.ctx.err(
                    &self.key(k),
                    format!(
                        "unknown key{context}; expected one of: {}",
                        allowed.join(", ")
                    ),
                );
            }
        }
        Ok(())
    }

    /// The value at `k`, if present.
    pub fn get(&self, k: &str) -> Option<&'a Value> {
        self.table.get(k)
    }

    /// The value at `k`, or a "missing required key" error saying what was expected.
    pub fn req(&self, k: &str, expected: &str) -> Res<&'a Value> {
        self.table.get(k).ok_or_else(|| {
            self.ctx.error(
                &self.key(k),
                format!("missing required key (expected {expected})"),
            )
        })
    }

    /// Applies `f` to the value at `k` if present.
    pub fn opt<T>(
        &self,
        k: &str,
        f: impl FnOnce(&Ctx, &str, &'a Value) -> Res<T>,
    ) -> Res<Option<T>> {
        match self.table.get(k) {
            Some(v) => f(self.ctx, &self.key(k), v).map(Some),
            None => Ok(None),
        }
    }

    /// Applies `f` to the required value at `k`.
    pub fn need<T>(
        &self,
        k: &str,
        expected: &str,
        f: impl FnOnce(&Ctx, &str, &'a Value) -> Res<T>,
    ) -> Res<T> {
        let v = self.req(k, expected)?;
        f(self.ctx, &self.key(k), v)
    }
}
