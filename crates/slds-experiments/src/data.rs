//! The corpus of the experiments: loading, standardisation, and splits held
//! out by subject.

use anyhow::{bail, Context, Result};
use ndarray::{Array1, Array2, ArrayView2};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use slds_figure::{Dataset, MotionLabel, MotionSequence};
use std::collections::BTreeMap;
use std::path::Path;

/// The two motion classes, in the order used for block indices.
pub const CLASSES: [MotionLabel; 2] = [MotionLabel::Walk, MotionLabel::Run];

/// Class names for reports (the paper says "jog"; CMU labels say "run").
pub fn class_name(c: usize) -> &'static str {
    ["walk", "jog/run"][c]
}

/// The corpus and where it came from.
pub struct Corpus {
    /// Every sequence.
    pub sequences: Vec<MotionSequence>,
    /// One-line description of the source.
    pub source: String,
    /// True for the built-in synthetic corpus.
    pub synthetic: bool,
    /// What kind of data it is.
    pub kind: DataKind,
}

/// What kind of data a run used; the report's first line says which.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum DataKind {
    /// Real motion capture: the converted CMU sequences shipped in [`SHIPPED_DIR`].
    Shipped,
    /// Real motion capture read from raw ASF/AMC/BVH files (`--data DIR`).
    Raw,
    /// Real motion capture read from converted CSVs (`--data DIR`).
    Converted,
    /// The built-in synthetic corpus (`--synthetic`).
    Synthetic,
}

impl DataKind {
    /// The report's first line for this kind of data (`what`: the source line).
    pub fn first_line(self, what: &str) -> String {
        match self {
            DataKind::Shipped => format!(
                "Data: real CMU motion capture, the converted sequences shipped in `{SHIPPED_DIR}/`."
            ),
            DataKind::Raw => {
                "Data: real motion capture, converted from the raw ASF/AMC/BVH files given with `--data`.".into()
            }
            DataKind::Converted => {
                "Data: real motion capture, converted sequences (CSV) given with `--data`.".into()
            }
            DataKind::Synthetic => format!(
                "**SYNTHETIC DATA**: this report was made from {what}, not from motion capture; run `cargo xtask paper` (no `--synthetic`) for the real CMU sequences."
            ),
        }
    }
}

/// The shipped converted CMU sequences, relative to the workspace root.
pub const SHIPPED_DIR: &str = "fixtures/cmu-sagittal";

/// The shipped converted CMU sequences (absolute path of this checkout).
pub fn shipped_dir() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(SHIPPED_DIR)
}

/// The README of the shipped directory.
const SHIPPED_README: &str = "# CMU walks and runs as 8-DOF sagittal sequences

Converted by `cargo xtask fixtures` from the CMU motion capture files listed in
`labels.tsv` (column `source`): 3-D forward kinematics of the ASF/AMC or BVH
skeleton, projection into the sagittal plane along the walking direction, the
8 pose channels of the paper's figure (torso_vx [m/s], torso_height [m], torso
pitch, hips, knees, neck [rad]), resampled from 120 Hz to 30 Hz with a
windowed-sinc low-pass (the same conversion as `slds convert`). One CSV per
trial; `labels.tsv` gives subject, label, frame count, rate and the person's
link lengths (m). `cargo xtask fixtures --check` regenerates them from the raw
files when those are present and fails if they differ.

The motion capture data is from mocap.cs.cmu.edu. The database was created
with funding from NSF EIA-0196217.
";

/// The files of [`SHIPPED_DIR`] converted from the raw data set in `raw`
/// (`(file name, contents)`).
pub fn shipped_files(raw: &Path) -> Result<Vec<(String, String)>> {
    let labels_path = raw.join("labels.tsv");
    let text = std::fs::read_to_string(&labels_path)
        .with_context(|| format!("reading {}", labels_path.display()))?;
    let rows = slds_figure::parse_labels(&text, &labels_path.display().to_string())?;
    let ds = slds_figure::load_dataset(raw, &slds_figure::LoadOptions::default())
        .with_context(|| format!("loading motion capture from {}", raw.display()))?;
    let names: Vec<String> = rows
        .iter()
        .map(|r| {
            let stem = Path::new(&r.file)
                .file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or("sequence");
            format!("{stem}.csv")
        })
        .collect();
    let sources: Vec<String> = rows.iter().map(|r| r.file.clone()).collect();
    for (k, n) in names.iter().enumerate() {
        if names[..k].contains(n) {
            bail!(
                "{}: two listed files convert to the same name {n}",
                labels_path.display()
            );
        }
    }
    let mut files = slds_figure::converted::converted_files(&ds, &names, &sources)?;
    files.push(("README.md".into(), SHIPPED_README.into()));
    Ok(files)
}

/// Where the experiments' data come from.
#[derive(Clone, Debug)]
pub enum DataSource {
    /// The converted CMU sequences shipped in the repository ([`SHIPPED_DIR`]).
    Shipped,
    /// A directory with a `labels.tsv`: raw ASF/AMC/BVH files, or converted CSVs.
    Dir(std::path::PathBuf),
    /// The built-in synthetic corpus.
    Synthetic,
}

/// Loads the corpus of `source`.
pub fn load_corpus(source: &DataSource, seed: u64) -> Result<Corpus> {
    let dir = match source {
        DataSource::Shipped => shipped_dir(),
        DataSource::Dir(d) => d.clone(),
        DataSource::Synthetic => {
            let cfg = slds_figure::synthetic::SyntheticConfig::default();
            let opts = cfg.check().context("synthetic corpus options")?;
            let ds = slds_figure::synthetic::synthetic_corpus(&opts, seed);
            return Ok(Corpus {
                source: format!(
                    "the built-in SYNTHETIC walk/jog corpus ({} sequences of {} simulated people, seed {seed})",
                    ds.len(),
                    ds.subjects().len()
                ),
                sequences: ds.sequences,
                synthetic: true,
                kind: DataKind::Synthetic,
            });
        }
    };
    let opts = slds_figure::LoadOptions::default();
    let mut ds: Dataset = slds_figure::load_dataset(&dir, &opts)
        .with_context(|| format!("loading motion capture from {}", dir.display()))?;
    if matches!(source, DataSource::Shipped) {
        // Name the shipped files relative to the workspace root in reports.
        for q in &mut ds.sequences {
            if let Some(name) = Path::new(&q.source).file_name().and_then(|n| n.to_str()) {
                q.source = format!("{SHIPPED_DIR}/{name}");
            }
        }
    }
    if ds.is_empty() {
        bail!("{}: no sequences", dir.display());
    }
    let shown = match source {
        DataSource::Shipped => {
            format!("{SHIPPED_DIR} (converted from the CMU files by `cargo xtask fixtures`)")
        }
        _ => dir.display().to_string(),
    };
    let converted = ds.sequences.iter().all(|q| {
        Path::new(&q.source)
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("csv"))
    });
    let kind = match source {
        DataSource::Shipped => DataKind::Shipped,
        _ if converted => DataKind::Converted,
        _ => DataKind::Raw,
    };
    Ok(Corpus {
        source: format!(
            "CMU motion capture in {shown} ({} sequences, {} frames at {} Hz after resampling)",
            ds.len(),
            ds.total_frames(),
            ds.sequences[0].fps
        ),
        sequences: ds.sequences,
        synthetic: false,
        kind,
    })
}

/// Class index of a sequence.
pub fn class_of(s: &MotionSequence) -> usize {
    CLASSES.iter().position(|c| *c == s.label).unwrap_or(0)
}

/// Per-channel standardisation fitted on training data.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Standardiser {
    /// Channel means.
    pub mean: Array1<f64>,
    /// Channel standard deviations (floored at `1e-6`).
    pub std: Array1<f64>,
}

impl Standardiser {
    /// Fits means and standard deviations over all frames of `seqs`.
    pub fn fit(seqs: &[&MotionSequence]) -> Self {
        let m = seqs[0].data.ncols();
        let mut n = 0.0;
        let mut sum = Array1::<f64>::zeros(m);
        let mut sq = Array1::<f64>::zeros(m);
        for s in seqs {
            for row in s.data.rows() {
                n += 1.0;
                sum += &row;
                sq += &row.mapv(|v| v * v);
            }
        }
        let mean = &sum / n;
        let std = (&sq / n - &mean.mapv(|v| v * v)).mapv(|v| v.max(0.0).sqrt().max(1e-6));
        Self { mean, std }
    }

    /// Standardised copy.
    pub fn apply(&self, y: ArrayView2<f64>) -> Array2<f64> {
        (&y - &self.mean) / &self.std
    }

    /// Back to the original units.
    pub fn invert(&self, z: ArrayView2<f64>) -> Array2<f64> {
        &z * &self.std + &self.mean
    }
}

/// One train/test split.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Fold {
    /// Index of the fold.
    pub index: usize,
    /// Subjects whose sequences are held out.
    pub test_subjects: Vec<String>,
    /// Indices (into the corpus) of training sequences.
    pub train: Vec<usize>,
    /// Indices of held-out sequences.
    pub test: Vec<usize>,
    /// How the split was made, including any fallback.
    pub note: String,
}

/// Splits held out by subject: subjects are shuffled (seeded) and dealt into
/// `k` groups; fold `f` holds out group `f`. When a fold's held-out set (or
/// its training set) lacks a class, one sequence of that class is moved
/// across and the note says so (the split is then by sequence for that class).
pub fn subject_folds(seqs: &[MotionSequence], k: usize, seed: u64) -> Vec<Fold> {
    let mut by_subject: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
    for (i, s) in seqs.iter().enumerate() {
        by_subject.entry(s.subject.as_str()).or_default().push(i);
    }
    let mut subjects: Vec<&str> = by_subject.keys().copied().collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_f01d);
    subjects.shuffle(&mut rng);
    let k = k.clamp(1, subjects.len().max(1));
    let mut folds = Vec::new();
    for f in 0..k {
        let test_subjects: Vec<String> = subjects
            .iter()
            .enumerate()
            .filter(|(j, _)| j % k == f)
            .map(|(_, s)| s.to_string())
            .collect();
        let mut test: Vec<usize> = Vec::new();
        let mut train: Vec<usize> = Vec::new();
        for (subj, idx) in &by_subject {
            if test_subjects.iter().any(|t| t == subj) {
                test.extend(idx);
            } else {
                train.extend(idx);
            }
        }
        let mut notes = vec![format!("held out by subject: {}", test_subjects.join(", "))];
        for c in 0..CLASSES.len() {
            for (from_train, what) in [(true, "held-out"), (false, "training")] {
                let (src, dst) = if from_train {
                    (&mut train, &mut test)
                } else {
                    (&mut test, &mut train)
                };
                let dst_has = dst.iter().any(|&i| class_of(&seqs[i]) == c);
                let src_count = src.iter().filter(|&&i| class_of(&seqs[i]) == c).count();
                if !dst_has && src_count >= 2 {
                    let pos = src
                        .iter()
                        .position(|&i| class_of(&seqs[i]) == c)
                        .expect("counted");
                    let moved = src.remove(pos);
                    dst.push(moved);
                    notes.push(format!(
                        "no {} {} sequence: moved {} ({}) across (held out by sequence for this class)",
                        what,
                        class_name(c),
                        seqs[moved].source,
                        seqs[moved].subject
                    ));
                }
            }
        }
        train.sort_unstable();
        test.sort_unstable();
        folds.push(Fold {
            index: f,
            test_subjects,
            train,
            test,
            note: notes.join("; "),
        });
    }
    folds
}

#[cfg(test)]
mod tests {
    use super::*;

    fn corpus() -> Vec<MotionSequence> {
        load_corpus(&DataSource::Synthetic, 7).unwrap().sequences
    }

    #[test]
    fn folds_partition_and_hold_out_subjects() {
        let seqs = corpus();
        let folds = subject_folds(&seqs, 3, 1);
        assert_eq!(folds.len(), 3);
        for f in &folds {
            assert_eq!(f.train.len() + f.test.len(), seqs.len());
            for &i in &f.train {
                assert!(!f.test.contains(&i));
            }
            for c in 0..2 {
                assert!(f.train.iter().any(|&i| class_of(&seqs[i]) == c));
                assert!(f.test.iter().any(|&i| class_of(&seqs[i]) == c));
            }
            // Held out by subject: no subject on both sides (synthetic data has both classes per subject).
            for &i in &f.test {
                assert!(f.test_subjects.contains(&seqs[i].subject));
            }
        }
        // Every subject is held out exactly once.
        let mut all: Vec<String> = folds.iter().flat_map(|f| f.test_subjects.clone()).collect();
        all.sort();
        all.dedup();
        let mut subj: Vec<String> = seqs.iter().map(|s| s.subject.clone()).collect();
        subj.sort();
        subj.dedup();
        assert_eq!(all, subj);
    }

    #[test]
    fn standardiser_round_trips() {
        let seqs = corpus();
        let refs: Vec<&MotionSequence> = seqs.iter().collect();
        let st = Standardiser::fit(&refs);
        let z = st.apply(seqs[0].data.view());
        let back = st.invert(z.view());
        let err = (&back - &seqs[0].data)
            .mapv(f64::abs)
            .fold(0.0f64, |a, &b| a.max(b));
        assert!(err < 1e-9);
    }

    /// The shipped converted sequences equal a fresh conversion of the raw
    /// CMU files (run `cargo xtask fixtures` when this fails), and loading
    /// them gives the raw loader's sequences bit for bit.
    #[test]
    fn shipped_sequences_are_fresh() {
        let raw = match std::env::var_os("SLDS_MOCAP_DIR") {
            Some(d) => std::path::PathBuf::from(d),
            None => Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/mocap/cmu"),
        };
        if !raw.join("labels.tsv").is_file() {
            assert!(
                std::env::var("CI").as_deref() != Ok("true"),
                "CI=true but {} is absent",
                raw.display()
            );
            eprintln!(
                "shipped_sequences_are_fresh: skipped, {} not found",
                raw.display()
            );
            return;
        }
        for (name, want) in shipped_files(&raw).unwrap() {
            let path = shipped_dir().join(&name);
            let have = std::fs::read_to_string(&path).unwrap_or_default();
            assert!(
                have == want,
                "{} is stale: run `cargo xtask fixtures`",
                path.display()
            );
        }
        let a = load_corpus(&DataSource::Shipped, 0).unwrap();
        let b = load_corpus(&DataSource::Dir(raw), 0).unwrap();
        assert!(!a.synthetic && a.sequences.len() == b.sequences.len());
        for (x, y) in a.sequences.iter().zip(&b.sequences) {
            assert_eq!(x.data, y.data);
            assert_eq!((x.label, &x.subject, x.fps), (y.label, &y.subject, y.fps));
            assert_eq!(x.link_lengths, y.link_lengths);
        }
    }
}
