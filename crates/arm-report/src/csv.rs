//! `run.csv`: one row per control cycle, written and read back bit-exactly.
//!
//! Header (n = number of links):
//!
//! ```text
//! t,qL1..qLn,qa1..qan,dqL1_hat..dqLn_hat,dqa1_hat..dqan_hat,f_L1..f_Ln,f_a1..f_an,
//! fhat_L1..fhat_Ln,fhat_a1..fhat_an,u1..un,seq,dqL1..dqLn,dqa1..dqan
//! ```
//!
//! (one line, no spaces) — the columns the paper's figures need, then the sample sequence
//! number and the true speeds; a run that tracked a motion reference adds `,qd1..qdn`, the
//! link reference. Every `f64` is written as the shortest decimal string that
//! parses back to the same bits (Ryu: `1.0`, `0.001`, `1e-7`, `-0.0`, `NaN`, `inf`), so equal
//! numbers always give equal bytes and [`read_run_csv`] restores a [`RunRecord`] exactly
//! (except NaN payloads). Lines end with `\n`.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::Path;

use arm_control::record::{CycleRecord, RunRecord};
use shared_types::MAX_LINKS;

/// One per-link array of a [`CycleRecord`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Field {
    QL,
    QA,
    DqLHat,
    DqAHat,
    FL,
    FA,
    FhatL,
    FhatA,
    U,
    DqL,
    DqA,
    Qd,
}

impl Field {
    fn get(self, r: &CycleRecord) -> &[f64; MAX_LINKS] {
        match self {
            Field::QL => &r.q_l,
            Field::QA => &r.q_a,
            Field::DqLHat => &r.dq_l_hat,
            Field::DqAHat => &r.dq_a_hat,
            Field::FL => &r.f_l,
            Field::FA => &r.f_a,
            Field::FhatL => &r.fhat_l,
            Field::FhatA => &r.fhat_a,
            Field::U => &r.u,
            Field::DqL => &r.dq_l,
            Field::DqA => &r.dq_a,
            Field::Qd => &r.qd,
        }
    }

    fn get_mut(self, r: &mut CycleRecord) -> &mut [f64; MAX_LINKS] {
        match self {
            Field::QL => &mut r.q_l,
            Field::QA => &mut r.q_a,
            Field::DqLHat => &mut r.dq_l_hat,
            Field::DqAHat => &mut r.dq_a_hat,
            Field::FL => &mut r.f_l,
            Field::FA => &mut r.f_a,
            Field::FhatL => &mut r.fhat_l,
            Field::FhatA => &mut r.fhat_a,
            Field::U => &mut r.u,
            Field::DqL => &mut r.dq_l,
            Field::DqA => &mut r.dq_a,
            Field::Qd => &mut r.qd,
        }
    }
}

/// Column groups after `t`, in file order: (prefix, suffix, field); column i (1-based) of a
/// group is named `{prefix}{i}{suffix}`.
const MAIN_GROUPS: [(&str, &str, Field); 9] = [
    ("qL", "", Field::QL),
    ("qa", "", Field::QA),
    ("dqL", "_hat", Field::DqLHat),
    ("dqa", "_hat", Field::DqAHat),
    ("f_L", "", Field::FL),
    ("f_a", "", Field::FA),
    ("fhat_L", "", Field::FhatL),
    ("fhat_a", "", Field::FhatA),
    ("u", "", Field::U),
];

/// Column groups after `seq`.
const EXTRA_GROUPS: [(&str, &str, Field); 2] = [("dqL", "", Field::DqL), ("dqa", "", Field::DqA)];

/// The reference's column group, last, in runs with motion.
const REFERENCE_GROUP: [(&str, &str, Field); 1] = [("qd", "", Field::Qd)];

/// Why `run.csv` could not be read.
#[derive(Debug, thiserror::Error)]
pub enum CsvError {
    /// The file could not be read.
    #[error("cannot read run csv: {0}")]
    Io(#[from] io::Error),
    /// The file is empty or its header is not one that [`write_run_csv`] writes.
    #[error("run csv header not recognised: {0}")]
    Header(String),
    /// A data row has the wrong number of fields.
    #[error("run csv line {line}: expected {expected} fields, found {found}")]
    FieldCount {
        /// 1-based line number.
        line: usize,
        /// Columns in the header.
        expected: usize,
        /// Fields found on the line.
        found: usize,
    },
    /// A field is not a number.
    #[error("run csv line {line}, column {column}: cannot parse {value:?} as a number")]
    Parse {
        /// 1-based line number.
        line: usize,
        /// Column name from the header.
        column: String,
        /// The offending text.
        value: String,
    },
}

fn check_n(n: usize) -> io::Result<()> {
    if n == 0 || n > MAX_LINKS {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("run has n = {n} links, expected 1..={MAX_LINKS}"),
        ));
    }
    Ok(())
}

fn push_group(out: &mut String, groups: &[(&str, &str, Field)], n: usize) {
    for (prefix, suffix, _) in groups {
        for i in 1..=n {
            out.push(',');
            out.push_str(prefix);
            out.push_str(&i.to_string());
            out.push_str(suffix);
        }
    }
}

/// The header line of `run.csv` for `n` links (without the line end).
pub fn csv_header(n: usize) -> String {
    let mut h = String::from("t");
    push_group(&mut h, &MAIN_GROUPS, n);
    h.push_str(",seq");
    push_group(&mut h, &EXTRA_GROUPS, n);
    h
}

/// The header of a run with a motion reference: [`csv_header`] and `qd1..qdn`.
pub fn csv_header_with_reference(n: usize) -> String {
    let mut h = csv_header(n);
    push_group(&mut h, &REFERENCE_GROUP, n);
    h
}

/// Writes `run` as `run.csv` to `path` (created or truncated). See the [module docs](self).
///
/// Fails with `InvalidInput` if `run.n` is 0 or above [`MAX_LINKS`].
pub fn write_run_csv(path: &Path, run: &RunRecord) -> io::Result<()> {
    let file = File::create(path)?;
    let mut w = BufWriter::with_capacity(1 << 16, file);
    write_run_csv_to(&mut w, run)?;
    w.flush()
}

/// Writes `run` in the `run.csv` format to any writer (buffer it: many small writes).
pub fn write_run_csv_to<W: Write>(w: &mut W, run: &RunRecord) -> io::Result<()> {
    let n = run.n;
    check_n(n)?;
    let header = if run.reference {
        csv_header_with_reference(n)
    } else {
        csv_header(n)
    };
    w.write_all(header.as_bytes())?;
    w.write_all(b"\n")?;
    let mut num = zmij::Buffer::new();
    let mut int = itoa_buf::Buffer::new();
    for r in &run.records {
        w.write_all(num.format(r.t).as_bytes())?;
        for (_, _, field) in &MAIN_GROUPS {
            for &x in &field.get(r)[..n] {
                w.write_all(b",")?;
                w.write_all(num.format(x).as_bytes())?;
            }
        }
        w.write_all(b",")?;
        w.write_all(int.format(r.seq))?;
        let tail: &[(&str, &str, Field)] = if run.reference {
            &[EXTRA_GROUPS[0], EXTRA_GROUPS[1], REFERENCE_GROUP[0]]
        } else {
            &EXTRA_GROUPS
        };
        for (_, _, field) in tail {
            for &x in &field.get(r)[..n] {
                w.write_all(b",")?;
                w.write_all(num.format(x).as_bytes())?;
            }
        }
        w.write_all(b"\n")?;
    }
    Ok(())
}

/// Tiny allocation-free u64 formatter (decimal).
mod itoa_buf {
    pub struct Buffer([u8; 20]);

    impl Buffer {
        pub fn new() -> Self {
            Self([0; 20])
        }

        pub fn format(&mut self, mut v: u64) -> &[u8] {
            let mut i = self.0.len();
            loop {
                i -= 1;
                self.0[i] = b'0' + (v % 10) as u8;
                v /= 10;
                if v == 0 {
                    break;
                }
            }
            &self.0[i..]
        }
    }
}

/// Where a column's value goes.
#[derive(Debug, Clone, Copy)]
enum Target {
    T,
    Seq,
    Arr(Field, usize),
}

fn layout(n: usize, with_extra: bool, with_reference: bool) -> Vec<Target> {
    let mut v = vec![Target::T];
    for (_, _, f) in &MAIN_GROUPS {
        v.extend((0..n).map(|i| Target::Arr(*f, i)));
    }
    if with_extra {
        v.push(Target::Seq);
        for (_, _, f) in &EXTRA_GROUPS {
            v.extend((0..n).map(|i| Target::Arr(*f, i)));
        }
    }
    if with_reference {
        v.extend((0..n).map(|i| Target::Arr(Field::Qd, i)));
    }
    v
}

/// Recognises the header: (n, whether the `seq,dqL..,dqa..` columns are present, whether
/// the `qd..` ones are).
fn parse_header(header: &str) -> Result<(usize, bool, bool), CsvError> {
    let cols = header.split(',').count();
    if cols >= 14 && (cols - 2).is_multiple_of(12) {
        let n = (cols - 2) / 12;
        if n <= MAX_LINKS && header == csv_header_with_reference(n) {
            return Ok((n, true, true));
        }
    }
    // With the extra columns: 11 n + 2; without (older files): 9 n + 1.
    if cols >= 13 && (cols - 2).is_multiple_of(11) {
        let n = (cols - 2) / 11;
        if n <= MAX_LINKS && header == csv_header(n) {
            return Ok((n, true, false));
        }
    }
    if cols >= 10 && (cols - 1).is_multiple_of(9) {
        let n = (cols - 1) / 9;
        let mut base = String::from("t");
        push_group(&mut base, &MAIN_GROUPS, n);
        if n <= MAX_LINKS && header == base {
            return Ok((n, false, false));
        }
    }
    let shown: String = header.chars().take(120).collect();
    Err(CsvError::Header(format!(
        "{shown:?} ({cols} columns; expected `t,qL1,...` with 11 n + 2 columns, n <= {MAX_LINKS})"
    )))
}

/// Reads a `run.csv` written by [`write_run_csv`] back into a [`RunRecord`].
///
/// `n` comes from the header. The file does not store the loop rate nor whether NDO
/// compensation was on: `rate_hz` is estimated from `seq` and `t` of the first and last rows
/// (snapped to an integer when within 1e-9 of one, 0 for fewer than two rows) and `ndo` is
/// `false`; set them from `summary.json` when they matter. Files without the
/// `seq,dqL..,dqa..` columns are accepted too (then `seq` = row index, true speeds = 0).
pub fn read_run_csv(path: &Path) -> Result<RunRecord, CsvError> {
    let text = std::fs::read_to_string(path)?;
    parse_run_csv(&text)
}

/// Parses the text of a `run.csv` (see [`read_run_csv`]).
pub fn parse_run_csv(text: &str) -> Result<RunRecord, CsvError> {
    let mut lines = text.lines();
    let header = lines
        .next()
        .ok_or_else(|| CsvError::Header("empty file".into()))?;
    let (n, with_extra, reference) = parse_header(header)?;
    let targets = layout(n, with_extra, reference);
    let mut records = Vec::with_capacity(text.len() / (targets.len() * 12).max(1));
    for (idx, line) in lines.enumerate() {
        if line.is_empty() {
            continue;
        }
        let line_no = idx + 2;
        let mut rec = CycleRecord {
            seq: records.len() as u64,
            ..CycleRecord::default()
        };
        let mut found = 0usize;
        for (col, field) in line.split(',').enumerate() {
            found += 1;
            let Some(target) = targets.get(col) else {
                continue;
            };
            let bad = || CsvError::Parse {
                line: line_no,
                column: header.split(',').nth(col).unwrap_or("?").to_string(),
                value: field.to_string(),
            };
            match *target {
                Target::T => rec.t = field.parse().map_err(|_| bad())?,
                Target::Seq => rec.seq = field.parse().map_err(|_| bad())?,
                Target::Arr(f, i) => f.get_mut(&mut rec)[i] = field.parse().map_err(|_| bad())?,
            }
        }
        if found != targets.len() {
            return Err(CsvError::FieldCount {
                line: line_no,
                expected: targets.len(),
                found,
            });
        }
        records.push(rec);
    }
    let rate_hz = estimate_rate(&records);
    Ok(RunRecord {
        n,
        rate_hz,
        ndo: false,
        reference,
        records,
    })
}

fn estimate_rate(records: &[CycleRecord]) -> f64 {
    let (Some(first), Some(last)) = (records.first(), records.last()) else {
        return 0.0;
    };
    let dt = last.t - first.t;
    let steps = last.seq.wrapping_sub(first.seq) as f64;
    if records.len() < 2 || dt <= 0.0 || steps <= 0.0 {
        return 0.0;
    }
    let rate = steps / dt;
    if (rate - rate.round()).abs() <= 1e-9 * rate {
        rate.round()
    } else {
        rate
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn bits(a: &[f64; MAX_LINKS]) -> Vec<u64> {
        a.iter().map(|x| x.to_bits()).collect()
    }

    fn assert_same(a: &RunRecord, b: &RunRecord) {
        assert_eq!(a.n, b.n);
        assert_eq!(a.records.len(), b.records.len());
        for (x, y) in a.records.iter().zip(&b.records) {
            assert_eq!(x.seq, y.seq);
            assert_eq!(x.t.to_bits(), y.t.to_bits());
            for f in MAIN_GROUPS.iter().chain(&EXTRA_GROUPS).map(|g| g.2) {
                assert_eq!(bits(f.get(x)), bits(f.get(y)), "{f:?} differs");
            }
        }
    }

    /// A record with awkward numbers in the first n entries (rest stays 0 as the reader
    /// leaves it).
    fn sample_run(n: usize, len: usize) -> RunRecord {
        let specials = [
            0.0,
            -0.0,
            1.0,
            -1.5,
            0.1,
            1.0 / 3.0,
            1e-300,
            5e-324,
            f64::MIN_POSITIVE,
            f64::MAX,
            -f64::MAX,
            1e21,
            123456789.125,
            f64::INFINITY,
            f64::NEG_INFINITY,
            std::f64::consts::PI,
        ];
        let mut k = 0usize;
        let records = (0..len)
            .map(|s| {
                let mut r = CycleRecord {
                    seq: s as u64 + 7,
                    t: (s as f64 + 7.0) / 1000.0,
                    ..CycleRecord::default()
                };
                for f in MAIN_GROUPS.iter().chain(&EXTRA_GROUPS).map(|g| g.2) {
                    for x in &mut f.get_mut(&mut r)[..n] {
                        k += 1;
                        *x = if k.is_multiple_of(3) {
                            specials[k % specials.len()]
                        } else {
                            (k as f64 * 0.7311).sin() * 10f64.powi((k % 9) as i32 - 4)
                        };
                    }
                }
                r
            })
            .collect();
        RunRecord {
            n,
            rate_hz: 1000.0,
            ndo: false,
            reference: false,
            records,
        }
    }

    #[test]
    fn header_is_exact() {
        assert_eq!(
            csv_header(2),
            "t,qL1,qL2,qa1,qa2,dqL1_hat,dqL2_hat,dqa1_hat,dqa2_hat,f_L1,f_L2,f_a1,f_a2,\
             fhat_L1,fhat_L2,fhat_a1,fhat_a2,u1,u2,seq,dqL1,dqL2,dqa1,dqa2"
        );
        assert_eq!(csv_header(16).split(',').count(), 11 * 16 + 2);
    }

    #[test]
    fn round_trip_is_bit_exact() {
        let dir = tempfile::tempdir().unwrap();
        for n in [1, 2, 3, 4, 16] {
            let run = sample_run(n, 300);
            let path = dir.path().join(format!("run{n}.csv"));
            write_run_csv(&path, &run).unwrap();
            let back = read_run_csv(&path).unwrap();
            assert_same(&run, &back);
            assert_eq!(back.rate_hz, 1000.0);
            // Same numbers, same bytes.
            let path2 = dir.path().join(format!("run{n}b.csv"));
            write_run_csv(&path2, &back).unwrap();
            assert_eq!(
                std::fs::read(&path).unwrap(),
                std::fs::read(&path2).unwrap()
            );
        }
    }

    #[test]
    fn formats_are_shortest_round_trip() {
        let mut run = sample_run(1, 1);
        run.records[0].t = 0.001;
        run.records[0].q_l[0] = 1.0;
        run.records[0].q_a[0] = -0.0;
        run.records[0].u[0] = 1e-7;
        let mut out = Vec::new();
        write_run_csv_to(&mut out, &run).unwrap();
        let text = String::from_utf8(out).unwrap();
        let row: Vec<&str> = text.lines().nth(1).unwrap().split(',').collect();
        assert_eq!(row[0], "0.001");
        assert_eq!(row[1], "1.0");
        assert_eq!(row[2], "-0.0");
        assert_eq!(row[9], "1e-7");
        assert_eq!(row[10], "7");
    }

    #[test]
    fn reads_files_without_extra_columns() {
        let text = "t,qL1,qa1,dqL1_hat,dqa1_hat,f_L1,f_a1,fhat_L1,fhat_a1,u1\n\
                    0,1,2,3,4,5,6,7,8,9\n0.5,1,2,3,4,5,6,7,8,9\n";
        let run = parse_run_csv(text).unwrap();
        assert_eq!(run.n, 1);
        assert_eq!(run.records.len(), 2);
        assert_eq!(run.records[1].seq, 1);
        assert_eq!(run.records[1].u[0], 9.0);
        assert_eq!(run.rate_hz, 2.0);
    }

    #[test]
    fn rejects_bad_input() {
        assert!(matches!(parse_run_csv(""), Err(CsvError::Header(_))));
        assert!(matches!(parse_run_csv("a,b,c\n"), Err(CsvError::Header(_))));
        let h = csv_header(1);
        let short = format!("{h}\n1,2,3\n");
        assert!(matches!(
            parse_run_csv(&short),
            Err(CsvError::FieldCount { line: 2, .. })
        ));
        let bad = format!("{h}\n0,x,0,0,0,0,0,0,0,0,0,0,0\n");
        match parse_run_csv(&bad) {
            Err(CsvError::Parse { column, .. }) => assert_eq!(column, "qL1"),
            other => panic!("unexpected {other:?}"),
        }
        let run = RunRecord {
            n: 17,
            rate_hz: 1.0,
            ndo: true,
            reference: false,
            records: vec![],
        };
        assert!(write_run_csv_to(&mut Vec::new(), &run).is_err());
    }

    proptest! {
        #[test]
        fn any_finite_or_infinite_value_round_trips(
            vals in proptest::collection::vec(any::<f64>().prop_filter("no NaN", |x| !x.is_nan()), 23),
            seq in any::<u64>(),
        ) {
            let mut r = CycleRecord { seq, t: vals[0], ..CycleRecord::default() };
            let mut it = vals[1..].iter();
            for f in MAIN_GROUPS.iter().chain(&EXTRA_GROUPS).map(|g| g.2) {
                for x in &mut f.get_mut(&mut r)[..2] {
                    *x = *it.next().unwrap_or(&0.0);
                }
            }
            let run = RunRecord { n: 2, rate_hz: 0.0, ndo: false, reference: false, records: vec![r] };
            let mut out = Vec::new();
            write_run_csv_to(&mut out, &run).unwrap();
            let back = parse_run_csv(std::str::from_utf8(&out).unwrap()).unwrap();
            assert_same(&run, &back);
        }
    }
}
