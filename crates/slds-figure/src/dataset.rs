//! The labelled data-set loader (`labels.tsv` + AMC/BVH files).

use crate::error::{FigureError, Result};
use crate::figure::{sequence_from_track, ExtractOptions, MotionLabel, MotionSequence};
use crate::kinematics::{asf_key_track, bvh_key_track};
use crate::mocap::{read_amc, read_asf, read_bvh, Asf, BvhOptions};
use crate::resample::{ResampleConfig, Resampler};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// Loader options before validation (see [`LoadConfig::check`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LoadConfig {
    /// Output frame rate; `None` keeps the files' rate. Default `Some(30.0)`.
    pub target_fps: Option<f64>,
    /// Low-pass / resampling options.
    pub resample: ResampleConfig,
    /// Drop the first BVH frame (the T-pose added by the CMU conversion). Default true.
    pub drop_bvh_first_frame: bool,
    /// Metres per BVH length unit. Default `0.0254 / 0.45` (the CMU ASF unit,
    /// which the BVH conversions keep).
    pub bvh_metres_per_unit: f64,
    /// Skeleton used for AMC files whose subject has no `<subject>.asf`,
    /// relative to the data-set directory. Default `amc/35.asf`.
    pub stand_in_asf: PathBuf,
    /// Frame rate assumed for AMC files (they carry none). Default 120.
    pub amc_fps: f64,
}

impl Default for LoadConfig {
    fn default() -> Self {
        LoadConfig {
            target_fps: Some(30.0),
            resample: ResampleConfig::default(),
            drop_bvh_first_frame: true,
            bvh_metres_per_unit: 0.0254 / 0.45,
            stand_in_asf: PathBuf::from("amc/35.asf"),
            amc_fps: 120.0,
        }
    }
}

impl LoadConfig {
    /// Validates the options.
    pub fn check(&self) -> Result<LoadOptions> {
        if let Some(f) = self.target_fps {
            if !(f.is_finite() && f > 0.0) {
                return Err(FigureError::config("target_fps", f, "must be positive"));
            }
        }
        if !(self.bvh_metres_per_unit.is_finite() && self.bvh_metres_per_unit > 0.0) {
            return Err(FigureError::config(
                "bvh_metres_per_unit",
                self.bvh_metres_per_unit,
                "must be positive",
            ));
        }
        if !(self.amc_fps.is_finite() && self.amc_fps > 0.0) {
            return Err(FigureError::config(
                "amc_fps",
                self.amc_fps,
                "must be positive",
            ));
        }
        let resampler = self.resample.check()?;
        Ok(LoadOptions {
            cfg: self.clone(),
            resampler,
        })
    }
}

/// Validated loader options.
#[derive(Clone, Debug, PartialEq)]
pub struct LoadOptions {
    cfg: LoadConfig,
    resampler: Resampler,
}

impl Default for LoadOptions {
    /// `LoadConfig::default()`, validated.
    fn default() -> Self {
        LoadOptions {
            cfg: LoadConfig::default(),
            resampler: Resampler::default(),
        }
    }
}

impl LoadOptions {
    /// The options.
    pub fn config(&self) -> &LoadConfig {
        &self.cfg
    }

    fn extract(&self) -> ExtractOptions {
        ExtractOptions {
            target_fps: self.cfg.target_fps,
            resampler: self.resampler.clone(),
        }
    }
}

/// One row of `labels.tsv`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LabelRow {
    /// Path relative to the data-set directory.
    pub file: String,
    /// Subject id.
    pub subject: String,
    /// Walk or run.
    pub label: MotionLabel,
    /// Frame count as listed (for BVH: the `Frames:` header, T-pose included).
    pub frames: usize,
    /// Frame rate as listed.
    pub fps: f64,
}

/// Parses `labels.tsv` (tab-separated, header with at least `file`, `subject`,
/// `label`, `frames`, `fps`, in any order).
pub fn parse_labels(text: &str, file: &str) -> Result<Vec<LabelRow>> {
    let mut lines = text
        .split('\n')
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim_end_matches('\r')))
        .filter(|(_, l)| !l.trim().is_empty() && !l.starts_with('#'));
    let (hl, header) = lines
        .next()
        .ok_or_else(|| FigureError::parse(file, 0, "a header line", "end of file"))?;
    let cols: Vec<&str> = header.split('\t').map(|s| s.trim()).collect();
    let col = |name: &str| {
        cols.iter()
            .position(|c| c.eq_ignore_ascii_case(name))
            .ok_or_else(|| FigureError::parse(file, hl, format!("a '{name}' column"), header))
    };
    let (cf, cs, cl, cn, cr) = (
        col("file")?,
        col("subject")?,
        col("label")?,
        col("frames")?,
        col("fps")?,
    );
    let mut rows = Vec::new();
    for (ln, l) in lines {
        let f: Vec<&str> = l.split('\t').map(|s| s.trim()).collect();
        let get = |i: usize, what: &str| {
            f.get(i)
                .copied()
                .ok_or_else(|| FigureError::parse(file, ln, format!("a '{what}' field"), l))
        };
        let label_s = get(cl, "label")?;
        let frames_s = get(cn, "frames")?;
        let fps_s = get(cr, "fps")?;
        rows.push(LabelRow {
            file: get(cf, "file")?.to_string(),
            subject: get(cs, "subject")?.to_string(),
            label: MotionLabel::parse(label_s)
                .ok_or_else(|| FigureError::parse(file, ln, "'walk' or 'run'", label_s))?,
            frames: frames_s
                .parse()
                .map_err(|_| FigureError::parse(file, ln, "an integer frame count", frames_s))?,
            fps: fps_s
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite() && *x > 0.0)
                .ok_or_else(|| FigureError::parse(file, ln, "a positive fps", fps_s))?,
        });
    }
    Ok(rows)
}

/// A set of labelled motion sequences.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Dataset {
    /// The sequences.
    pub sequences: Vec<MotionSequence>,
}

impl Dataset {
    /// Number of sequences.
    pub fn len(&self) -> usize {
        self.sequences.len()
    }

    /// True when there are no sequences.
    pub fn is_empty(&self) -> bool {
        self.sequences.is_empty()
    }

    /// Total number of frames.
    pub fn total_frames(&self) -> usize {
        self.sequences.iter().map(|s| s.n_frames()).sum()
    }

    /// Subject ids, sorted, without repeats.
    pub fn subjects(&self) -> Vec<&str> {
        let mut s: Vec<&str> = self.sequences.iter().map(|s| s.subject.as_str()).collect();
        s.sort_unstable();
        s.dedup();
        s
    }

    /// Sequences grouped by subject.
    pub fn by_subject(&self) -> BTreeMap<&str, Vec<&MotionSequence>> {
        let mut m: BTreeMap<&str, Vec<&MotionSequence>> = BTreeMap::new();
        for s in &self.sequences {
            m.entry(s.subject.as_str()).or_default().push(s);
        }
        m
    }

    /// Sequences with the given label.
    pub fn by_label(&self, label: MotionLabel) -> Vec<&MotionSequence> {
        self.sequences.iter().filter(|s| s.label == label).collect()
    }

    /// Sequences of one subject with one label.
    pub fn select(&self, subject: &str, label: MotionLabel) -> Vec<&MotionSequence> {
        self.sequences
            .iter()
            .filter(|s| s.subject == subject && s.label == label)
            .collect()
    }
}

/// Reads one AMC/BVH file into a key-joint track; also returns the raw frame
/// count as `labels.tsv` counts it (BVH: the `Frames:` header).
fn load_track(
    path: &Path,
    asf: Option<&Asf>,
    opts: &LoadOptions,
) -> Result<(crate::kinematics::KeyTrack, usize)> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let source = path.display().to_string();
    match ext.as_str() {
        "amc" => {
            let asf = asf.ok_or_else(|| {
                FigureError::input(source.clone(), "an AMC file needs an ASF skeleton")
            })?;
            let amc = read_amc(path)?;
            Ok((asf_key_track(asf, &amc, opts.cfg.amc_fps)?, amc.n_frames()))
        }
        "bvh" => {
            let bvh = read_bvh(
                path,
                &BvhOptions {
                    drop_first_frame: opts.cfg.drop_bvh_first_frame,
                },
            )?;
            Ok((
                bvh_key_track(&bvh, opts.cfg.bvh_metres_per_unit)?,
                bvh.header_frames,
            ))
        }
        _ => Err(FigureError::input(
            source,
            "unknown extension (expected .amc or .bvh)",
        )),
    }
}

/// Loads one AMC (skeleton `asf`) or BVH file into a [`MotionSequence`].
/// `asf` is needed for AMC files only.
pub fn load_sequence(
    path: &Path,
    asf: Option<&Asf>,
    label: MotionLabel,
    subject: &str,
    opts: &LoadOptions,
) -> Result<MotionSequence> {
    let (track, _) = load_track(path, asf, opts)?;
    sequence_from_track(
        &track,
        label,
        subject,
        &path.display().to_string(),
        &opts.extract(),
    )
}

/// Loads every file listed in `<dir>/labels.tsv`.
///
/// A directory whose listed files are all `.csv` is a converted data set
/// (see [`crate::converted`]): it is read with [`crate::converted::load_converted`].
///
/// AMC files use `<subject>.asf` from their own directory (subject = file
/// stem before `_`), else the stand-in skeleton [`LoadConfig::stand_in_asf`]
/// (recorded in the sequence's notes). A listed frame count that disagrees
/// with the file is an error.
pub fn load_dataset(dir: &Path, opts: &LoadOptions) -> Result<Dataset> {
    let labels_path = dir.join("labels.tsv");
    let text =
        std::fs::read_to_string(&labels_path).map_err(|e| FigureError::io(&labels_path, e))?;
    let rows = parse_labels(&text, &labels_path.display().to_string())?;
    if !rows.is_empty() && rows.iter().all(|r| r.file.ends_with(".csv")) {
        return crate::converted::load_converted(dir);
    }
    let mut asfs: HashMap<PathBuf, Asf> = HashMap::new();
    let mut sequences = Vec::with_capacity(rows.len());
    for (i, row) in rows.iter().enumerate() {
        let path = dir.join(&row.file);
        let is_amc = path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| e.eq_ignore_ascii_case("amc"));
        let mut stand_in_note = None;
        let asf = if is_amc {
            let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("");
            let subj = stem.split('_').next().unwrap_or(stem);
            let own = path.with_file_name(format!("{subj}.asf"));
            let asf_path = if own.is_file() {
                own
            } else {
                let s = dir.join(&opts.cfg.stand_in_asf);
                stand_in_note = Some(format!(
                    "no ASF for subject {subj}: used {} as a stand-in skeleton \
                     (the CMU AMC channel layout is shared; bone lengths and axes are the stand-in's)",
                    opts.cfg.stand_in_asf.display()
                ));
                s
            };
            if !asfs.contains_key(&asf_path) {
                let a = read_asf(&asf_path)?;
                asfs.insert(asf_path.clone(), a);
            }
            asfs.get(&asf_path)
        } else {
            None
        };
        let (track, raw) = load_track(&path, asf, opts)?;
        if raw != row.frames {
            return Err(FigureError::input(
                format!("{} row {} ({})", labels_path.display(), i + 1, row.file),
                format!("lists {} frames, the file has {raw}", row.frames),
            ));
        }
        let mut seq = sequence_from_track(
            &track,
            row.label,
            &row.subject,
            &path.display().to_string(),
            &opts.extract(),
        )?;
        if (row.fps - track.fps).abs() > 1e-3 * row.fps {
            seq.notes.push(format!(
                "labels.tsv lists {} fps; the file's rate {} was used",
                row.fps, track.fps
            ));
        }
        if let Some(n) = stand_in_note {
            seq.notes.insert(0, n);
        }
        sequences.push(seq);
    }
    Ok(Dataset { sequences })
}
