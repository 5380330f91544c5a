//! The cells of the loop's per-cycle CSV rows (the driver's `DriverRow` in `arm-driver`, the
//! stages' rows in `arm-stage`), written by each process's [`CsvLog`] thread, and the reader
//! the launcher merges them with into `run.csv` / `timing.csv`.
//!
//! Floats are written in their shortest round-trip form, so the launcher parses back exactly
//! the bits each process computed (what makes lockstep runs byte-identical to the in-process
//! simulator). Formatting is most of what the writer threads cost, so floats go through
//! `zmij` (several times faster than `core::fmt`; the digits are ryu's, a positive exponent
//! is written `e+21`) and integers through `itoa`.
//!
//! [`CsvLog`]: crate::CsvLog

use std::fmt::Write as _;
use std::path::Path;

/// Appends `,{p}{i}` for each prefix p, links i = 1..=n.
pub fn push_columns(h: &mut String, prefixes: &[&str], n: usize) {
    for p in prefixes {
        for i in 1..=n {
            let _ = write!(h, ",{p}{i}");
        }
    }
}

/// Appends `,{v}` for each value, in its shortest round-trip form.
pub fn push_values<'a>(out: &mut String, values: impl Iterator<Item = &'a f64>) {
    let mut buf = zmij::Buffer::new();
    for &v in values {
        out.push(',');
        out.push_str(buf.format(v));
    }
}

/// Appends `,{v}` for each integer.
pub fn push_ints<I: itoa::Integer>(out: &mut String, values: impl IntoIterator<Item = I>) {
    let mut buf = itoa::Buffer::new();
    for v in values {
        out.push(',');
        out.push_str(buf.format(v));
    }
}

/// Reads a log written with these cells (a driver's or a stage's rows): the header's column names and the rows as
/// numbers (integers parse as f64 exactly below 2^53; `seq` is always below that).
pub fn read_log(path: &Path) -> std::io::Result<(Vec<String>, Vec<Vec<f64>>)> {
    let text = std::fs::read_to_string(path)?;
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .unwrap_or_default()
        .split(',')
        .map(str::to_owned)
        .collect();
    let mut rows = Vec::new();
    for (i, line) in lines.enumerate() {
        let row: Result<Vec<f64>, _> = line.split(',').map(str::parse::<f64>).collect();
        match row {
            Ok(r) if r.len() == header.len() => rows.push(r),
            // A process killed mid-write leaves at most one torn last line: skip it, say so.
            _ => {
                tracing::warn!(path = %path.display(), line = i + 2, "skipping malformed log line")
            }
        }
    }
    Ok((header, rows))
}
