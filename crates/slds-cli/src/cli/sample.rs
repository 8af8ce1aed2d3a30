//! `slds sample`.

use std::path::PathBuf;

use anyhow::{bail, Result};
use ndarray::Array2;
use rand::SeedableRng;

use super::common;

/// Draw a sequence (s, x, y) from a model.
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Example:\n  slds sample model.json -T 500 --seed 7 --out y.csv --states s.csv --x x.csv\n\n\
y is written as CSV with header y0,y1,…; --states writes one column `s` (0-based regimes); \
--x writes the states with header x0,x1,…. The same seed gives the same draw."
)]
pub struct SampleArgs {
    /// Model file (JSON or bincode).
    pub model: PathBuf,
    /// Number of time steps.
    #[arg(short = 'T', long = "steps")]
    pub steps: usize,
    /// Random seed (ChaCha8).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output CSV of the observations y (T × M).
    #[arg(long, short)]
    pub out: PathBuf,
    /// Also write the regimes s (T × 1) to this CSV.
    #[arg(long)]
    pub states: Option<PathBuf>,
    /// Also write the continuous states x (T × N) to this CSV.
    #[arg(long)]
    pub x: Option<PathBuf>,
}

/// `slds sample`.
pub fn run(a: SampleArgs) -> Result<()> {
    if a.steps == 0 {
        bail!("-T/--steps must be at least 1");
    }
    let file = common::load_model_file(&a.model)?;
    let model = &file.model;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(a.seed);
    let sample = model.sample(a.steps, &mut rng);
    let y = slds::io::to_csv(Some(&common::header("y", model.obs_dim())), &sample.y);
    // Write the optional outputs first and y last, so that y exists only if all succeeded.
    if let Some(p) = &a.states {
        let s = Array2::from_shape_fn((a.steps, 1), |(t, _)| sample.s[t] as f64);
        common::write_output(p, slds::io::to_csv(Some(&["s".to_string()]), &s).as_bytes())?;
    }
    if let Some(p) = &a.x {
        let x = slds::io::to_csv(Some(&common::header("x", model.state_dim())), &sample.x);
        common::write_output(p, x.as_bytes())?;
    }
    common::write_output(&a.out, y.as_bytes())?;
    Ok(())
}
