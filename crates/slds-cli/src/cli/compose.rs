//! `slds compose`.

use std::path::PathBuf;

use anyhow::{anyhow, bail, Result};
use slds::learn::persist::{Block, ModelFile};

use super::common;

/// Build a composite model from several models (docs/math.md §8).
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Example:\n  slds compose walk.json jog.json --names walk,jog --eps 0.01 --out both.json\n\n\
The regimes of the parts are stacked in the order given; within a block the part's own \
transitions are kept with weight 1 − eps, and with probability eps the chain leaves the \
block for another block's entry distribution. The block names and offsets are stored in the \
model file (the `blocks` field) for `slds segment`. All parts must share N, M and the order.\n\n\
Switch resets (--reset): a change of block draws the continuous state afresh from the entered \
regime's initial-state distribution (its `initial_state` mean and covariance) instead of \
continuing the motion, so a splice of two recordings is not charged to either block's process \
noise (Bracegirdle & Barber, AISTATS 2011). Stored in the model file's `reset` field and used by \
every engine (variational: order 1 only). EM learns the initial state from where the training \
recordings start (e.g. standing); to segment windows cut from recordings, fit the parts with \
`slds fit --initial-state occupancy`, so that a reset enters a block where its motion usually is.\n\n\
Emission: without --tie-emission the composite shares the emission only if all parts have an \
identical one, else each regime keeps its part's C, d, R. With --tie-emission all parts must \
have the same C and d (else an error names the part and regime), and the composite gets one \
shared emission whose R is the average of the parts' R (a part with per-regime emissions \
contributes the average of its regimes' R): the paper's one shared R."
)]
pub struct ComposeArgs {
    /// Model files (two or more, or one to name its block).
    #[arg(required = true)]
    pub models: Vec<PathBuf>,
    /// Block names, comma separated (default: the file stems).
    #[arg(long, value_delimiter = ',')]
    pub names: Option<Vec<String>>,
    /// Probability of switching block at each step.
    #[arg(long, default_value_t = 0.01)]
    pub eps: f64,
    /// Switch resets: a change of block redraws the state from the entered regime's
    /// initial-state distribution [default: off].
    #[arg(long)]
    pub reset: bool,
    /// Tie the emission across the parts: require equal C and d, share the average R
    /// [default: off, per-regime emission when the parts' emissions differ].
    #[arg(long)]
    pub tie_emission: bool,
    /// Output model file (`.json` = JSON, else bincode).
    #[arg(long, short)]
    pub out: PathBuf,
}

/// `slds compose`.
pub fn run(a: ComposeArgs) -> Result<()> {
    if !(a.eps.is_finite() && (0.0..=1.0).contains(&a.eps)) {
        bail!("--eps must be in [0, 1], got {}", a.eps);
    }
    let files: Vec<ModelFile> = a
        .models
        .iter()
        .map(|p| common::load_model_file(p))
        .collect::<Result<_>>()?;
    let mut names: Vec<String> = match &a.names {
        Some(n) => {
            if n.len() != a.models.len() {
                bail!(
                    "--names has {} names for {} models",
                    n.len(),
                    a.models.len()
                );
            }
            n.clone()
        }
        None => a
            .models
            .iter()
            .map(|p| {
                p.file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_else(|| "block".into())
            })
            .collect(),
    };
    if a.names.is_none() {
        // Default names are the file stems; make repeated stems unique.
        for k in 1..names.len() {
            if names[..k].contains(&names[k]) {
                names[k] = format!("{}_{k}", names[k]);
            }
        }
    }
    for (k, n) in names.iter().enumerate() {
        if n.is_empty() || n.contains(',') || n.contains(char::is_whitespace) {
            bail!("--names: block name {k} ({n:?}) must be non-empty, without commas or spaces");
        }
        if names[..k].contains(n) {
            bail!("--names: block name {n:?} is used twice");
        }
    }
    let refs: Vec<&slds::infer::SldsModel> = files.iter().map(|f| &f.model).collect();
    let opts = slds::infer::ComposeOptions {
        eps: a.eps,
        reset: a.reset,
        tie_emission: a.tie_emission,
    };
    let comp = slds::infer::compose_with(&refs, opts).map_err(|e| {
        let detail = match &e {
            slds::infer::InferError::IncompatibleModels { index, .. } => {
                format!(
                    " ({} vs {})",
                    a.models[*index].display(),
                    a.models[0].display()
                )
            }
            slds::infer::InferError::EmissionMismatch { index, .. } => {
                format!(
                    " ({} vs {}; --tie-emission needs equal C and d)",
                    a.models[*index].display(),
                    a.models[0].display()
                )
            }
            _ => String::new(),
        };
        anyhow!("compose: {e}{detail}")
    })?;
    let blocks = names
        .into_iter()
        .enumerate()
        .map(|(b, name)| Block {
            name,
            offset: comp.offsets[b],
            len: comp.offsets[b + 1] - comp.offsets[b],
        })
        .collect();
    common::save_model_file(
        &a.out,
        &ModelFile {
            model: comp.model,
            blocks: Some(blocks),
        },
    )
}
