//! CSV text of benchmark rows through `Serialize`: the header is the row struct's field
//! names, in their order (written even when there are no rows), and numbers are written as
//! the shortest text that reads back to the same `f64` (see [`num`]).

use serde::Serialize;

/// The CSV text (header and one line per row) of `rows`.
pub fn to_csv<T: Serialize + Default>(rows: &[T]) -> Result<Vec<u8>, ::csv::Error> {
    if rows.is_empty() {
        return header::<T>();
    }
    let mut w = ::csv::Writer::from_writer(Vec::new());
    for r in rows {
        w.serialize(r)?;
    }
    into_bytes(w)
}

/// The header line alone: that of a default row.
fn header<T: Serialize + Default>() -> Result<Vec<u8>, ::csv::Error> {
    let mut w = ::csv::Writer::from_writer(Vec::new());
    w.serialize(T::default())?;
    let mut bytes = into_bytes(w)?;
    let end = bytes.iter().position(|&b| b == b'\n').map_or(0, |k| k + 1);
    bytes.truncate(end);
    Ok(bytes)
}

fn into_bytes(w: ::csv::Writer<Vec<u8>>) -> Result<Vec<u8>, ::csv::Error> {
    w.into_inner().map_err(|e| e.into_error().into())
}

/// `serialize_with` for an `f64`: Rust's shortest round-trip text (`{:?}`: `0.1`, `1.0`,
/// `2.5e-12`, `NaN`), as the benchmark files have always been written.
pub fn num<S: serde::Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(&format_args!("{v:?}"))
}

/// `serialize_with` for an `Option<f64>`: [`num`], or an empty cell for `None`.
pub fn opt_num<S: serde::Serializer>(v: &Option<f64>, s: S) -> Result<S::Ok, S::Error> {
    match v {
        Some(v) => num(v, s),
        None => s.serialize_none(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Default, Serialize)]
    struct Row {
        name: String,
        #[serde(serialize_with = "num")]
        x: f64,
        #[serde(serialize_with = "opt_num")]
        y: Option<f64>,
        n: Option<usize>,
    }

    #[test]
    fn header_order_numbers_and_empty_cells() {
        let rows = [
            Row {
                name: "a, b".into(),
                x: 1.0,
                y: Some(2.5e-12),
                n: Some(3),
            },
            Row {
                name: "c".into(),
                x: 0.1,
                ..Default::default()
            },
        ];
        let text = String::from_utf8(to_csv(&rows).unwrap()).unwrap();
        assert_eq!(text, "name,x,y,n\n\"a, b\",1.0,2.5e-12,3\nc,0.1,,\n");
    }

    #[test]
    fn no_rows_still_has_the_header() {
        let text = String::from_utf8(to_csv::<Row>(&[]).unwrap()).unwrap();
        assert_eq!(text, "name,x,y,n\n");
    }
}
