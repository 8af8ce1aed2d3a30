//! `slds convert`.

use std::path::PathBuf;

use anyhow::{bail, Result};
use slds::figure::mocap::{read_amc, read_asf, read_bvh, BvhOptions};
use slds::figure::{
    asf_key_track, bvh_key_track, sequence_from_track, ExtractOptions, MotionLabel, ResampleConfig,
    CHANNELS,
};

use super::common;

/// Convert a motion-capture file (AMC + ASF, or BVH) to the 8-DOF sagittal figure CSV.
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Examples:\n  slds convert 35_01.amc --asf 35.asf --fps 30 --out walk.csv\n  \
slds convert 07_01.bvh --fps 30 --out walk.csv\n\n\
The CSV has a header of the channel names (torso_vx [m/s], torso_height [m], then torso \
pitch, hips, knees, neck [rad]) and one row per frame, resampled to --fps with a \
windowed-sinc low-pass (--fps 0 keeps the source rate)."
)]
pub struct ConvertArgs {
    /// Input motion: `.amc` (needs --asf) or `.bvh`.
    pub input: PathBuf,
    /// ASF skeleton of an AMC file.
    #[arg(long)]
    pub asf: Option<PathBuf>,
    /// Output frame rate in Hz (0 = keep the source rate).
    #[arg(long, default_value_t = 30.0)]
    pub fps: f64,
    /// Frame rate of the AMC file (AMC files carry none).
    #[arg(long, default_value_t = 120.0)]
    pub amc_fps: f64,
    /// Metres per BVH length unit (default: the CMU ASF unit, 0.0254/0.45).
    #[arg(long, default_value_t = 0.0254 / 0.45)]
    pub bvh_scale: f64,
    /// Keep the first BVH frame (by default it is dropped: the CMU conversions add a T-pose).
    #[arg(long)]
    pub keep_first_frame: bool,
    /// Output CSV.
    #[arg(long, short)]
    pub out: PathBuf,
}

/// `slds convert`.
pub fn run(a: ConvertArgs) -> Result<()> {
    for (name, v, zero_ok) in [
        ("--fps", a.fps, true),
        ("--amc-fps", a.amc_fps, false),
        ("--bvh-scale", a.bvh_scale, false),
    ] {
        if !(v.is_finite() && (v > 0.0 || (zero_ok && v == 0.0))) {
            bail!("{name} must be a positive number, got {v}");
        }
    }
    let ext = a
        .input
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let track = match ext.as_str() {
        "amc" => {
            let Some(asf_path) = &a.asf else {
                bail!(
                    "{}: an AMC file needs its ASF skeleton (--asf FILE.asf)",
                    a.input.display()
                );
            };
            let asf = read_asf(asf_path)?;
            let amc = read_amc(&a.input)?;
            asf_key_track(&asf, &amc, a.amc_fps)?
        }
        "bvh" => {
            let bvh = read_bvh(
                &a.input,
                &BvhOptions {
                    drop_first_frame: !a.keep_first_frame,
                },
            )?;
            bvh_key_track(&bvh, a.bvh_scale)?
        }
        _ => bail!(
            "{}: unknown motion-capture format (expected .amc with --asf, or .bvh)",
            a.input.display()
        ),
    };
    let opts = ExtractOptions {
        target_fps: (a.fps > 0.0).then_some(a.fps),
        resampler: ResampleConfig::default().check()?,
    };
    let seq = sequence_from_track(
        &track,
        MotionLabel::Walk,
        "",
        &a.input.display().to_string(),
        &opts,
    )?;
    let header: Vec<String> = CHANNELS.iter().map(|s| s.to_string()).collect();
    common::write_output(
        &a.out,
        slds::io::to_csv(Some(&header), &seq.data).as_bytes(),
    )?;
    eprintln!(
        "slds: {} frames at {} Hz -> {}",
        seq.n_frames(),
        seq.fps,
        a.out.display()
    );
    Ok(())
}
