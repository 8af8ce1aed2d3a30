//! The tracking experiment of paper §5 (Fig. 2(c)–(e)): a constant-velocity
//! EKF against the SLDS multi-hypothesis tracker on image sequences rendered
//! from held-out walks.

use crate::data::Standardiser;
use anyhow::Result;
use serde::Serialize;
use slds_figure::track::{
    plot_tracking_errors, run_tracking, save_tracked_frames, StateMap, TrackConfig,
};
use slds_figure::MotionSequence;
use slds_infer::SldsModel;
use std::path::Path;

/// One tracked sequence.
#[derive(Clone, Debug, Serialize)]
pub struct TrackSeq {
    /// Source file.
    pub source: String,
    /// Frames tracked.
    pub frames: usize,
    /// Mean endpoint error of the constant-velocity EKF (px).
    pub cv_mean_px: f64,
    /// First frame the EKF lost the figure (`None`: never).
    pub cv_lost_at: Option<usize>,
    /// Mean endpoint error of the SLDS tracker (px).
    pub slds_mean_px: f64,
    /// First frame the SLDS tracker lost the figure.
    pub slds_lost_at: Option<usize>,
}

/// The experiment's summary.
#[derive(Clone, Debug, Serialize)]
pub struct TrackSummary {
    /// Which model drove the SLDS tracker.
    pub model: String,
    /// Loss threshold (px).
    pub lose_threshold_px: f64,
    /// Per sequence.
    pub sequences: Vec<TrackSeq>,
    /// Mean over sequences: `(cv, slds)` mean error (px).
    pub mean_error_px: (f64, f64),
    /// Mean frames kept before loss: `(cv, slds)`.
    pub mean_frames_kept: (f64, f64),
    /// Figure files.
    pub figures: Vec<String>,
}

/// Tracks `walks` (held-out, original units) with `model` (learned on
/// standardised data by `st`) and writes the figures to `out`. The
/// constant-velocity EKF's process noise is fitted on `train_walks` (their
/// second differences), so both trackers learn from the same data.
#[allow(clippy::too_many_arguments)]
pub fn run(
    walks: &[&MotionSequence],
    train_walks: &[&MotionSequence],
    model: &SldsModel,
    what: &str,
    st: &Standardiser,
    out: &Path,
    max_frames: usize,
    seed: u64,
) -> Result<TrackSummary> {
    let mut map = StateMap::identity();
    for c in 0..map.scale.len() {
        map.scale[c] = st.std[c];
        map.offset[c] = st.mean[c];
    }
    let cv = slds_figure::track::CvConfig::from_sequences(train_walks)
        .map_err(|e| anyhow::anyhow!("fitting the constant-velocity noise: {e}"))?;
    let cfg = TrackConfig {
        max_frames: Some(max_frames),
        seed,
        cv,
        ..TrackConfig::default()
    };
    let seqs: Vec<MotionSequence> = walks.iter().map(|s| (*s).clone()).collect();
    let rep =
        run_tracking(&seqs, model, &map, &cfg).map_err(|e| anyhow::anyhow!("tracking: {e}"))?;
    let mut figures = Vec::new();
    if let Some(st0) = rep.sequences.first() {
        let seq = &seqs[st0.index];
        let n = st0.n_frames;
        let chosen: Vec<usize> = [st0.first_tracked, 7, 14, 20, n - 1]
            .into_iter()
            .filter(|&f| f < n)
            .collect();
        for (run, name) in [
            (&st0.cv, "fig2c_track_cv.png"),
            (&st0.slds, "fig2de_track_slds.png"),
        ] {
            save_tracked_frames(&out.join(name), seq, st0, run, &chosen, true, &cfg)
                .map_err(|e| anyhow::anyhow!("drawing tracked frames: {e}"))?;
            figures.push(name.to_string());
        }
        for ext in ["svg", "png"] {
            let name = format!("tracking_error.{ext}");
            plot_tracking_errors(&out.join(&name), st0, cfg.lose_threshold_px)
                .map_err(|e| anyhow::anyhow!("plotting tracking errors: {e}"))?;
            figures.push(name);
        }
    }
    Ok(TrackSummary {
        model: what.into(),
        lose_threshold_px: rep.lose_threshold_px,
        mean_error_px: rep.mean_errors(),
        mean_frames_kept: rep.mean_frames_kept(),
        sequences: rep
            .sequences
            .iter()
            .map(|s| TrackSeq {
                source: s.source.clone(),
                frames: s.n_frames,
                cv_mean_px: s.cv.mean_error,
                cv_lost_at: s.cv.lost_at,
                slds_mean_px: s.slds.mean_error,
                slds_lost_at: s.slds.lost_at,
            })
            .collect(),
        figures,
    })
}
