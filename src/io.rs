//! Sequence files and atomic output.
//!
//! A sequence is a `T × M` array of `f64`, one row per time step, one column
//! per observed dimension; `NaN` marks a missing value. Two formats:
//!
//! - **CSV** (any extension but `.npy`): an optional header row (detected when
//!   a field of the first row is neither a number, empty, nor `NaN`), then one
//!   row per step. An empty field or `NaN`/`nan` is a missing value. Rows must
//!   all have the same number of fields. `#` starts a comment line.
//! - **NPY** (`.npy`): a 2-D float64 array, `T × M`, C or Fortran order.
//!
//! Every output of the workspace's tools goes through [`write_atomic`]: the
//! bytes are written to a temporary file in the destination's directory and
//! renamed over the destination only when complete, so a failure never leaves
//! a half-written file.

use ndarray::Array2;
use std::path::{Path, PathBuf};

/// Errors reading or writing sequence files.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum IoError {
    /// The file could not be opened, read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A CSV row has a different number of fields than the first row.
    #[error("{path}: line {line}: expected {expected} fields, found {found}")]
    Ragged {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// Field count of the first data row.
        expected: usize,
        /// Field count of this row.
        found: usize,
    },
    /// A CSV field is not a number.
    #[error("{path}: line {line}, field {field}: expected a number, `NaN` or an empty field, found {value:?}")]
    NotANumber {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// 1-based field number.
        field: usize,
        /// The offending text.
        value: String,
    },
    /// The file holds no data rows.
    #[error("{path}: no data rows (expected at least one time step)")]
    Empty {
        /// The file.
        path: PathBuf,
    },
    /// The CSV could not be parsed (quoting, encoding).
    #[error("{path}: line {line}: malformed CSV: {message}")]
    Csv {
        /// The file.
        path: PathBuf,
        /// 1-based line number (0 when unknown).
        line: usize,
        /// The parser's message.
        message: String,
    },
    /// The NPY file is malformed or not a 2-D float64 array.
    #[error("{path}: not a 2-D float64 NPY array (T × M): {message}")]
    Npy {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// A labels file or label column has an empty label.
    #[error("{path}: line {line}: empty label (every frame needs a label)")]
    EmptyLabel {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
    },
    /// The CSV has no header column of the requested name.
    #[error("{path}: no column named {column:?} in the header (columns: {found})")]
    NoSuchColumn {
        /// The file.
        path: PathBuf,
        /// The requested column.
        column: String,
        /// The header's columns, comma separated (or "no header").
        found: String,
    },
    /// A value is infinite (`NaN` means missing; infinities are not allowed).
    #[error("{path}: row {row}, column {col}: value is infinite")]
    Infinite {
        /// The file.
        path: PathBuf,
        /// 1-based data row.
        row: usize,
        /// 1-based column.
        col: usize,
    },
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> IoError + '_ {
    move |source| IoError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Reads a sequence (`T × M`) from a CSV or NPY file, chosen by extension.
pub fn read_sequence(path: &Path) -> Result<Array2<f64>, IoError> {
    let is_npy = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("npy"));
    let a = if is_npy {
        read_npy(path)?
    } else {
        let bytes = std::fs::read(path).map_err(io_err(path))?;
        parse_csv(path, &bytes)?
    };
    if a.nrows() == 0 || a.ncols() == 0 {
        return Err(IoError::Empty {
            path: path.to_path_buf(),
        });
    }
    if let Some(((r, c), _)) = a.indexed_iter().find(|(_, v)| v.is_infinite()) {
        return Err(IoError::Infinite {
            path: path.to_path_buf(),
            row: r + 1,
            col: c + 1,
        });
    }
    Ok(a)
}

fn read_npy(path: &Path) -> Result<Array2<f64>, IoError> {
    use ndarray_npy::ReadNpyExt;
    let f = std::fs::File::open(path).map_err(io_err(path))?;
    Array2::<f64>::read_npy(std::io::BufReader::new(f)).map_err(|e| IoError::Npy {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

fn parse_field(s: &str) -> Option<f64> {
    let t = s.trim();
    if t.is_empty() {
        return Some(f64::NAN);
    }
    if t.eq_ignore_ascii_case("nan") {
        return Some(f64::NAN);
    }
    t.parse::<f64>().ok()
}

/// Parses CSV bytes (see the module docs). `path` is used in error messages.
pub fn parse_csv(path: &Path, bytes: &[u8]) -> Result<Array2<f64>, IoError> {
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .comment(Some(b'#'))
        .trim(csv::Trim::All)
        .from_reader(bytes);
    let mut data: Vec<f64> = Vec::new();
    let mut ncols: Option<usize> = None;
    let mut nrows = 0usize;
    let mut first = true;
    for rec in rdr.records() {
        let rec = rec.map_err(|e| IoError::Csv {
            path: path.to_path_buf(),
            line: e.position().map(|p| p.line() as usize).unwrap_or(0),
            message: e.to_string(),
        })?;
        let line = rec.position().map(|p| p.line() as usize).unwrap_or(0);
        // A blank line parses as one empty field: skip it.
        if rec.len() == 1 && rec[0].trim().is_empty() {
            continue;
        }
        if first {
            first = false;
            if rec.iter().any(|f| parse_field(f).is_none()) {
                // Header row: its width still fixes the column count.
                ncols = Some(rec.len());
                continue;
            }
        }
        let expected = *ncols.get_or_insert(rec.len());
        if rec.len() != expected {
            return Err(IoError::Ragged {
                path: path.to_path_buf(),
                line,
                expected,
                found: rec.len(),
            });
        }
        for (k, f) in rec.iter().enumerate() {
            let v = parse_field(f).ok_or_else(|| IoError::NotANumber {
                path: path.to_path_buf(),
                line,
                field: k + 1,
                value: f.to_string(),
            })?;
            data.push(v);
        }
        nrows += 1;
    }
    let ncols = ncols.unwrap_or(0);
    if nrows == 0 {
        return Err(IoError::Empty {
            path: path.to_path_buf(),
        });
    }
    Ok(Array2::from_shape_vec((nrows, ncols), data).expect("row lengths checked"))
}

/// Reads a labels file: one label (any text without commas) per frame, one
/// frame per line, `#` comments and blank lines skipped. If a field of the
/// first line is `label` (any case), that line is a header and its `label`
/// column is used; otherwise every line's first field is the label.
pub fn read_labels(path: &Path) -> Result<Vec<String>, IoError> {
    let bytes = std::fs::read(path).map_err(io_err(path))?;
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .comment(Some(b'#'))
        .trim(csv::Trim::All)
        .from_reader(&bytes[..]);
    let mut col = 0;
    let mut first = true;
    let mut out = Vec::new();
    for rec in rdr.records() {
        let rec = rec.map_err(|e| IoError::Csv {
            path: path.to_path_buf(),
            line: e.position().map(|p| p.line() as usize).unwrap_or(0),
            message: e.to_string(),
        })?;
        let line = rec.position().map(|p| p.line() as usize).unwrap_or(0);
        if rec.len() == 1 && rec[0].trim().is_empty() {
            continue;
        }
        if first {
            first = false;
            if let Some(c) = rec.iter().position(|f| f.eq_ignore_ascii_case("label")) {
                col = c;
                continue;
            }
        }
        let f = rec.get(col).unwrap_or("").trim();
        if f.is_empty() {
            return Err(IoError::EmptyLabel {
                path: path.to_path_buf(),
                line,
            });
        }
        out.push(f.to_string());
    }
    if out.is_empty() {
        return Err(IoError::Empty {
            path: path.to_path_buf(),
        });
    }
    Ok(out)
}

/// Reads a CSV sequence whose header names a label column `column`: returns
/// the other columns as the sequence (parsed as by [`read_sequence`]) and the
/// column's labels, one per row.
pub fn read_sequence_with_labels(
    path: &Path,
    column: &str,
) -> Result<(Array2<f64>, Vec<String>), IoError> {
    let bytes = std::fs::read(path).map_err(io_err(path))?;
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .comment(Some(b'#'))
        .trim(csv::Trim::All)
        .from_reader(&bytes[..]);
    let mut width: Option<usize> = None;
    let mut col = 0;
    let mut labels = Vec::new();
    let mut data = Vec::new();
    for rec in rdr.records() {
        let rec = rec.map_err(|e| IoError::Csv {
            path: path.to_path_buf(),
            line: e.position().map(|p| p.line() as usize).unwrap_or(0),
            message: e.to_string(),
        })?;
        let line = rec.position().map(|p| p.line() as usize).unwrap_or(0);
        if rec.len() == 1 && rec[0].trim().is_empty() {
            continue;
        }
        let Some(w) = width else {
            col = rec
                .iter()
                .position(|f| f == column)
                .ok_or_else(|| IoError::NoSuchColumn {
                    path: path.to_path_buf(),
                    column: column.to_string(),
                    found: if rec.iter().all(|f| parse_field(f).is_some()) {
                        "no header".into()
                    } else {
                        rec.iter().collect::<Vec<_>>().join(", ")
                    },
                })?;
            width = Some(rec.len());
            continue;
        };
        if rec.len() != w {
            return Err(IoError::Ragged {
                path: path.to_path_buf(),
                line,
                expected: w,
                found: rec.len(),
            });
        }
        let row = labels.len() + 1;
        for (k, f) in rec.iter().enumerate() {
            if k == col {
                if f.is_empty() {
                    return Err(IoError::EmptyLabel {
                        path: path.to_path_buf(),
                        line,
                    });
                }
                labels.push(f.to_string());
                continue;
            }
            let v = parse_field(f).ok_or_else(|| IoError::NotANumber {
                path: path.to_path_buf(),
                line,
                field: k + 1,
                value: f.to_string(),
            })?;
            if v.is_infinite() {
                return Err(IoError::Infinite {
                    path: path.to_path_buf(),
                    row,
                    col: k + 1,
                });
            }
            data.push(v);
        }
    }
    let w = width.unwrap_or(1) - 1;
    if labels.is_empty() || w == 0 {
        return Err(IoError::Empty {
            path: path.to_path_buf(),
        });
    }
    let a = Array2::from_shape_vec((labels.len(), w), data).expect("row lengths checked");
    Ok((a, labels))
}

/// Formats a `T × M` array as CSV text with an optional header (missing values as `NaN`).
pub fn to_csv(header: Option<&[String]>, a: &Array2<f64>) -> String {
    let mut s = String::new();
    if let Some(h) = header {
        s.push_str(&h.join(","));
        s.push('\n');
    }
    for row in a.rows() {
        let fields: Vec<String> = row.iter().map(|v| format!("{v}")).collect();
        s.push_str(&fields.join(","));
        s.push('\n');
    }
    s
}

/// Writes `bytes` to `path` atomically ([`slds_gauss::fs::write_atomic`]: a
/// uniquely named temporary file in the same directory, synced, renamed over
/// `path`, then the directory synced), so no reader ever sees a partial file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), IoError> {
    slds_gauss::fs::write_atomic(path, bytes).map_err(io_err(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p() -> &'static Path {
        Path::new("t.csv")
    }

    #[test]
    fn header_missing_and_values() {
        let a = parse_csv(p(), b"a,b\n1,2\n,NaN\n3.5,-1e-3\n").unwrap();
        assert_eq!(a.dim(), (3, 2));
        assert_eq!(a[[0, 1]], 2.0);
        assert!(a[[1, 0]].is_nan() && a[[1, 1]].is_nan());
        assert_eq!(a[[2, 1]], -1e-3);
    }

    #[test]
    fn no_header_crlf_comments() {
        let a = parse_csv(p(), b"# c\r\n1,2\r\n3,4\r\n").unwrap();
        assert_eq!(a.dim(), (2, 2));
        assert_eq!(a[[1, 0]], 3.0);
    }

    #[test]
    fn ragged_row_names_line() {
        match parse_csv(p(), b"1,2\n3\n") {
            Err(IoError::Ragged {
                line: 2,
                expected: 2,
                found: 1,
                ..
            }) => {}
            other => panic!("unexpected {other:?}"),
        }
    }

    #[test]
    fn non_numeric_names_line_and_field() {
        match parse_csv(p(), b"1,2\n3,x\n") {
            Err(IoError::NotANumber {
                line: 2, field: 2, ..
            }) => {}
            other => panic!("unexpected {other:?}"),
        }
    }

    #[test]
    fn empty_is_error() {
        assert!(matches!(
            parse_csv(p(), b"a,b\n"),
            Err(IoError::Empty { .. })
        ));
    }

    #[test]
    fn csv_round_trip() {
        let a = ndarray::array![[1.0, f64::NAN], [0.1, 2.5e10]];
        let s = to_csv(Some(&["x".into(), "y".into()]), &a);
        let b = parse_csv(p(), s.as_bytes()).unwrap();
        assert_eq!(b[[0, 0]], 1.0);
        assert!(b[[0, 1]].is_nan());
        assert_eq!(b[[1, 0]], 0.1);
        assert_eq!(b[[1, 1]], 2.5e10);
    }

    #[test]
    fn atomic_write_leaves_no_temp() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("out.csv");
        write_atomic(&f, b"1,2\n").unwrap();
        assert_eq!(std::fs::read(&f).unwrap(), b"1,2\n");
        let n = std::fs::read_dir(dir.path()).unwrap().count();
        assert_eq!(n, 1);
    }

    #[test]
    fn npy_round_trip_and_bad_npy() {
        use ndarray_npy::WriteNpyExt;
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("a.npy");
        let a = ndarray::array![[1.0, 2.0, 3.0], [4.0, f64::NAN, 6.0]];
        let mut buf = Vec::new();
        a.write_npy(&mut buf).unwrap();
        std::fs::write(&f, &buf).unwrap();
        let b = read_sequence(&f).unwrap();
        assert_eq!(b.dim(), (2, 3));
        assert_eq!(b[[1, 2]], 6.0);
        std::fs::write(&f, &buf[..buf.len() / 2]).unwrap();
        assert!(matches!(read_sequence(&f), Err(IoError::Npy { .. })));
    }

    #[test]
    fn labels_files_and_label_columns() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("l.csv");
        std::fs::write(&f, "frame,label\n0,walk\n1,walk\n\n2,run\n").unwrap();
        assert_eq!(read_labels(&f).unwrap(), ["walk", "walk", "run"]);
        std::fs::write(&f, "walk\nrun\n").unwrap();
        assert_eq!(read_labels(&f).unwrap(), ["walk", "run"]);
        std::fs::write(&f, "frame,label\n0,walk\n1,\n").unwrap();
        assert!(matches!(
            read_labels(&f),
            Err(IoError::EmptyLabel { line: 3, .. })
        ));
        let g = dir.path().join("y.csv");
        std::fs::write(&g, "a,class,b\n1,walk,2\n3,run,x\n").unwrap();
        match read_sequence_with_labels(&g, "class") {
            Err(IoError::NotANumber {
                line: 3, field: 3, ..
            }) => {}
            other => panic!("unexpected {other:?}"),
        }
        std::fs::write(&g, "a,class,b\n1,walk,2\n3,run,NaN\n").unwrap();
        let (y, l) = read_sequence_with_labels(&g, "class").unwrap();
        assert_eq!(y.dim(), (2, 2));
        assert_eq!(y[[1, 0]], 3.0);
        assert!(y[[1, 1]].is_nan());
        assert_eq!(l, ["walk", "run"]);
        assert!(matches!(
            read_sequence_with_labels(&g, "label"),
            Err(IoError::NoSuchColumn { .. })
        ));
    }

    #[test]
    fn infinite_rejected() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("a.csv");
        std::fs::write(&f, "1,inf\n").unwrap();
        assert!(matches!(
            read_sequence(&f),
            Err(IoError::Infinite { row: 1, col: 2, .. })
        ));
    }
}
