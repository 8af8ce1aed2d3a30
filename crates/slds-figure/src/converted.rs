//! Converted data sets: the 8-DOF sagittal sequences as one CSV per trial
//! plus a `labels.tsv` that carries the link lengths, so that a data set can
//! be shipped and loaded without the raw ASF/AMC/BVH files.
//!
//! Layout of a converted directory:
//!
//! * `<name>.csv`: a header of the channel names ([`CHANNELS`]) and one row
//!   per frame, every value written in Rust's shortest round-trip form, so
//!   reading it back gives the converted sequence bit for bit;
//! * `labels.tsv`: tab-separated, columns `file, subject, label, frames, fps,
//!   torso, neck_head, thigh, shin, source, notes` (link lengths in metres;
//!   `source` is the raw file the sequence was converted from, relative to the
//!   raw data set; `notes` joined by ` | `).
//!
//! [`load_dataset`](crate::load_dataset) reads such a directory when every
//! listed file is a `.csv`.

use std::path::Path;

use ndarray::Array2;

use crate::dataset::parse_labels;
use crate::error::{FigureError, Result};
use crate::figure::{LinkLengths, MotionSequence, CHANNELS, N_DOF};
use crate::Dataset;

/// Header of a converted `labels.tsv`.
pub const LABELS_HEADER: &str =
    "file\tsubject\tlabel\tframes\tfps\ttorso\tneck_head\tthigh\tshin\tsource\tnotes";

fn label_name(s: &MotionSequence) -> &'static str {
    match s.label {
        crate::MotionLabel::Walk => "walk",
        crate::MotionLabel::Run => "run",
    }
}

/// The CSV text of one sequence.
pub fn sequence_csv(s: &MotionSequence) -> String {
    let mut out = CHANNELS.join(",");
    out.push('\n');
    for row in s.data.rows() {
        let fields: Vec<String> = row.iter().map(|v| format!("{v}")).collect();
        out.push_str(&fields.join(","));
        out.push('\n');
    }
    out
}

/// The files of a converted data set, `(file name, contents)`, `labels.tsv`
/// last. `names[k]` is the CSV name of sequence `k` and `sources[k]` the raw
/// file it came from (relative, as it should be recorded). Tabs and line
/// breaks in notes are replaced by spaces.
pub fn converted_files(
    ds: &Dataset,
    names: &[String],
    sources: &[String],
) -> Result<Vec<(String, String)>> {
    if names.len() != ds.len() || sources.len() != ds.len() {
        return Err(FigureError::input(
            "converted data set",
            format!(
                "{} sequences but {} names and {} sources",
                ds.len(),
                names.len(),
                sources.len()
            ),
        ));
    }
    let clean = |s: &str| s.replace(['\t', '\n', '\r'], " ");
    let mut files = Vec::with_capacity(ds.len() + 1);
    let mut labels = String::from(LABELS_HEADER);
    labels.push('\n');
    for ((s, name), src) in ds.sequences.iter().zip(names).zip(sources) {
        if !name.ends_with(".csv") || name.contains(['\t', '\n', '/', '\\']) {
            return Err(FigureError::input(
                name.clone(),
                "a converted file name must be a plain `<name>.csv`",
            ));
        }
        files.push((name.clone(), sequence_csv(s)));
        let l = &s.link_lengths;
        labels.push_str(&format!(
            "{name}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\n",
            clean(&s.subject),
            label_name(s),
            s.data.nrows(),
            s.fps,
            l.torso,
            l.neck_head,
            l.thigh,
            l.shin,
            clean(src),
            s.notes
                .iter()
                .map(|n| clean(n))
                .collect::<Vec<_>>()
                .join(" | ")
        ));
    }
    files.push(("labels.tsv".into(), labels));
    Ok(files)
}

fn parse_sequence_csv(text: &str, file: &str) -> Result<Array2<f64>> {
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(true)
        .from_reader(text.as_bytes());
    let header = rdr
        .headers()
        .map_err(|e| FigureError::parse(file, 1, "a CSV header", e.to_string()))?
        .clone();
    let names: Vec<&str> = header.iter().map(str::trim).collect();
    if names != CHANNELS {
        return Err(FigureError::parse(
            file,
            1,
            format!("the header {}", CHANNELS.join(",")),
            names.join(","),
        ));
    }
    let mut values = Vec::new();
    let mut rows = 0;
    for (k, rec) in rdr.records().enumerate() {
        let line = k + 2;
        let rec = rec.map_err(|e| FigureError::parse(file, line, "a CSV row", e.to_string()))?;
        if rec.len() != N_DOF {
            return Err(FigureError::parse(
                file,
                line,
                format!("{N_DOF} fields"),
                format!("{} fields", rec.len()),
            ));
        }
        for f in rec.iter() {
            let v: f64 = f
                .trim()
                .parse()
                .ok()
                .filter(|v: &f64| v.is_finite())
                .ok_or_else(|| FigureError::parse(file, line, "a finite number", f))?;
            values.push(v);
        }
        rows += 1;
    }
    Array2::from_shape_vec((rows, N_DOF), values)
        .map_err(|e| FigureError::parse(file, 0, "a rectangular table", e.to_string()))
}

/// Loads a converted data set (see the module docs).
pub fn load_converted(dir: &Path) -> Result<Dataset> {
    let labels_path = dir.join("labels.tsv");
    let lname = labels_path.display().to_string();
    let text =
        std::fs::read_to_string(&labels_path).map_err(|e| FigureError::io(&labels_path, e))?;
    let rows = parse_labels(&text, &lname)?;
    // The columns beyond the common ones, by name.
    let mut lines = text
        .split('\n')
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim_end_matches('\r')))
        .filter(|(_, l)| !l.trim().is_empty() && !l.starts_with('#'));
    let (hl, header) = lines
        .next()
        .ok_or_else(|| FigureError::parse(&lname, 0, "a header line", "end of file"))?;
    let cols: Vec<&str> = header.split('\t').map(str::trim).collect();
    let col = |name: &str| {
        cols.iter()
            .position(|c| c.eq_ignore_ascii_case(name))
            .ok_or_else(|| FigureError::parse(&lname, hl, format!("a '{name}' column"), header))
    };
    let idx = [
        col("torso")?,
        col("neck_head")?,
        col("thigh")?,
        col("shin")?,
    ];
    let (csrc, cnotes) = (col("source")?, col("notes")?);
    let mut sequences = Vec::with_capacity(rows.len());
    for (row, (ln, line)) in rows.iter().zip(lines) {
        let f: Vec<&str> = line.split('\t').collect();
        let num = |i: usize, what: &str| -> Result<f64> {
            let s = f.get(i).map(|s| s.trim()).unwrap_or("");
            s.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite() && *v > 0.0)
                .ok_or_else(|| FigureError::parse(&lname, ln, format!("a positive {what}"), s))
        };
        let links = LinkLengths {
            torso: num(idx[0], "torso length")?,
            neck_head: num(idx[1], "neck_head length")?,
            thigh: num(idx[2], "thigh length")?,
            shin: num(idx[3], "shin length")?,
        };
        let path = dir.join(&row.file);
        let pname = path.display().to_string();
        let csv_text = std::fs::read_to_string(&path).map_err(|e| FigureError::io(&path, e))?;
        let data = parse_sequence_csv(&csv_text, &pname)?;
        if data.nrows() != row.frames {
            return Err(FigureError::input(
                format!("{lname} line {ln} ({})", row.file),
                format!("lists {} frames, the file has {}", row.frames, data.nrows()),
            ));
        }
        let source = f.get(csrc).map(|s| s.trim()).unwrap_or("");
        let mut notes = vec![format!("converted from {source}")];
        let listed = f.get(cnotes).map(|s| s.trim()).unwrap_or("");
        notes.extend(
            listed
                .split(" | ")
                .filter(|n| !n.is_empty())
                .map(str::to_string),
        );
        let seq = MotionSequence::new(data, row.fps, row.label, &row.subject, pname, links, notes)?;
        sequences.push(seq);
    }
    Ok(Dataset { sequences })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Writing a data set and loading it back gives the same poses bit for
    /// bit, the same labels, subjects, rates and link lengths.
    #[test]
    fn round_trip_is_exact() {
        let opts = crate::SyntheticConfig::default().check().unwrap();
        let ds = crate::synthetic_corpus(&opts, 3);
        let names: Vec<String> = (0..ds.len()).map(|k| format!("seq{k:02}.csv")).collect();
        let sources: Vec<String> = (0..ds.len()).map(|k| format!("synthetic/{k}")).collect();
        let files = converted_files(&ds, &names, &sources).unwrap();
        let dir = tempfile::tempdir().unwrap();
        for (n, c) in &files {
            std::fs::write(dir.path().join(n), c).unwrap();
        }
        let back = load_converted(dir.path()).unwrap();
        assert_eq!(back.len(), ds.len());
        for (a, b) in ds.sequences.iter().zip(&back.sequences) {
            assert_eq!(a.data, b.data);
            assert_eq!(a.label, b.label);
            assert_eq!(a.subject, b.subject);
            assert_eq!(a.fps, b.fps);
            assert_eq!(a.link_lengths, b.link_lengths);
        }
        // The generic loader dispatches on the .csv entries.
        let again = crate::load_dataset(dir.path(), &crate::LoadOptions::default()).unwrap();
        assert_eq!(again.sequences[0].data, ds.sequences[0].data);
    }

    #[test]
    fn bad_files_give_located_errors() {
        let dir = tempfile::tempdir().unwrap();
        let row = "a.csv\t35\twalk\t2\t30\t0.5\t0.25\t0.43\t0.42\tamc/35_01.amc\t\n";
        std::fs::write(
            dir.path().join("labels.tsv"),
            format!("{LABELS_HEADER}\n{row}"),
        )
        .unwrap();
        let head = CHANNELS.join(",");
        std::fs::write(
            dir.path().join("a.csv"),
            format!("{head}\n1,2,3,4,5,6,7,8\n1,2,3,x,5,6,7,8\n"),
        )
        .unwrap();
        let e = load_converted(dir.path()).unwrap_err().to_string();
        assert!(e.contains("a.csv:3") && e.contains("finite number"), "{e}");
        std::fs::write(
            dir.path().join("a.csv"),
            format!("{head}\n1,2,3,4,5,6,7,8\n"),
        )
        .unwrap();
        let e = load_converted(dir.path()).unwrap_err().to_string();
        assert!(e.contains("lists 2 frames, the file has 1"), "{e}");
        let bad_links = row.replace("0.43", "-1");
        std::fs::write(
            dir.path().join("labels.tsv"),
            format!("{LABELS_HEADER}\n{bad_links}"),
        )
        .unwrap();
        let e = load_converted(dir.path()).unwrap_err().to_string();
        assert!(e.contains("labels.tsv:2") && e.contains("thigh"), "{e}");
    }
}
