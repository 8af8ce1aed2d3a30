//! The binary behind `cargo xtask paper | track | check-engines | fixtures`.
//!
//! Run it through `cargo xtask`, which first makes sure the system
//! BLAS/LAPACK is installed.

use anyhow::Result;
use clap::{Parser, Subcommand};
use std::path::PathBuf;

mod accuracy;
mod data;
mod diagnose;
mod learning;
mod paper;
mod report;
mod splice;
mod tracking;

#[derive(Parser)]
#[command(
    name = "slds-experiments",
    about = "slds experiments (run through `cargo xtask`)"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// The paper's experiments (§5): learning, classification, prediction, synthesis, cost.
    Paper {
        /// Directory of labelled motion capture (a labels.tsv with raw ASF/AMC/BVH files or
        /// converted CSVs); default: the converted CMU sequences shipped in fixtures/cmu-sagittal.
        #[arg(long, conflicts_with = "synthetic")]
        data: Option<PathBuf>,
        /// Use the built-in synthetic corpus instead of motion capture.
        #[arg(long)]
        synthetic: bool,
        /// Report directory.
        #[arg(long, default_value = "target/paper")]
        out: PathBuf,
        /// Seed of every random choice.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// A reduced run (fewer models, splices and iterations) for CI.
        #[arg(long)]
        quick: bool,
        /// After the run, check the report and results files.
        #[arg(long)]
        verify: bool,
        /// Only these E-step engines (comma separated; default viterbi,gpb2,variational).
        #[arg(long, value_delimiter = ',')]
        engines: Option<Vec<String>>,
        /// Only these numbers of switching states per class (comma separated).
        #[arg(long, value_delimiter = ',')]
        states: Option<Vec<usize>>,
        /// Only these ablation variants (comma separated names, e.g. baseline,all).
        #[arg(long, value_delimiter = ',')]
        variants: Option<Vec<String>>,
    },
    /// The tracking experiment alone.
    Track {
        /// As for `paper`.
        #[arg(long, conflicts_with = "synthetic")]
        data: Option<PathBuf>,
        /// As for `paper`.
        #[arg(long)]
        synthetic: bool,
        #[arg(long, default_value = "target/track")]
        out: PathBuf,
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// Cross-engine consistency sweep.
    CheckEngines {
        /// The short version run by `cargo xtask test`.
        #[arg(long)]
        short: bool,
        /// Seed of the random models.
        #[arg(long, default_value_t = 2026)]
        seed: u64,
        /// Where the accuracy table (accuracy.md, accuracy.json) is written.
        #[arg(long, default_value = "target/check-engines")]
        out: PathBuf,
    },
    /// Regenerate the committed fixtures (or, with --check, verify them).
    Fixtures {
        #[arg(long)]
        check: bool,
    },
}

/// Regenerates (or, with `check`, compares) the committed fixtures: the
/// command-line fixtures of `slds::fixtures::generate`, and the converted CMU
/// sequences of [`data::SHIPPED_DIR`] when the raw motion capture is present
/// (`SLDS_MOCAP_DIR`, else `../shared/mocap/cmu`; required under `CI=true`).
/// Paths are relative to the workspace root.
fn fixtures(check: bool) -> Result<()> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let mut files: Vec<(PathBuf, String)> = slds::fixtures::generate();
    let raw = std::env::var_os("SLDS_MOCAP_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("../shared/mocap/cmu"));
    if raw.join("labels.tsv").is_file() {
        for (name, text) in data::shipped_files(&raw)? {
            files.push((PathBuf::from(data::SHIPPED_DIR).join(name), text));
        }
    } else if std::env::var("CI").as_deref() == Ok("true") {
        anyhow::bail!(
            "fixtures: CI=true but the raw motion capture {} is absent",
            raw.display()
        );
    } else {
        println!(
            "fixtures: {} not found; the converted CMU sequences in {} were not regenerated",
            raw.display(),
            data::SHIPPED_DIR
        );
    }
    let mut stale = Vec::new();
    for (rel, want) in files {
        let path = root.join(&rel);
        let have = std::fs::read_to_string(&path).unwrap_or_default();
        if have == want {
            continue;
        }
        if check {
            stale.push(rel.display().to_string());
        } else {
            if let Some(dir) = path.parent() {
                std::fs::create_dir_all(dir)?;
            }
            slds::io::write_atomic(&path, want.as_bytes()).map_err(|e| anyhow::anyhow!("{e}"))?;
            println!("fixtures: wrote {}", rel.display());
        }
    }
    if !stale.is_empty() {
        anyhow::bail!(
            "fixtures are stale: run `cargo xtask fixtures` ({})",
            stale.join(", ")
        );
    }
    println!("fixtures: up to date");
    Ok(())
}

fn source(data: Option<PathBuf>, synthetic: bool) -> data::DataSource {
    match (data, synthetic) {
        (_, true) => data::DataSource::Synthetic,
        (Some(d), false) => data::DataSource::Dir(d),
        (None, false) => data::DataSource::Shipped,
    }
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.cmd {
        Cmd::Paper {
            data,
            synthetic,
            out,
            seed,
            quick,
            verify,
            engines,
            states,
            variants,
        } => {
            let args = paper::PaperArgs {
                data: source(data, synthetic),
                out,
                seed,
                quick,
                verify,
                engines,
                states,
                variants,
            };
            paper::run(&args)?;
            Ok(())
        }
        Cmd::Track {
            data,
            synthetic,
            out,
            seed,
        } => paper::track_only(&source(data, synthetic), &out, seed),
        Cmd::CheckEngines { short, seed, out } => {
            let t = std::time::Instant::now();
            let report = slds_infer::testing::check_engines(short, seed)
                .map_err(|e| anyhow::anyhow!("check-engines: {e}"))?;
            println!("{report}");
            let failed = report.rows.iter().filter(|r| !r.passed()).count();
            println!(
                "check-engines: {} passed, {} failed ({:.1} s, seed {seed}{})",
                report.rows.len() - failed,
                failed,
                t.elapsed().as_secs_f64(),
                if short { ", short" } else { "" }
            );
            let acc = accuracy::run(short, seed, &out)?;
            println!(
                "check-engines: accuracy table ({} rows, {:.1} s) in {}",
                acc.rows.len(),
                acc.seconds,
                out.join("accuracy.md").display()
            );
            if failed > 0 {
                anyhow::bail!("{failed} engine comparison(s) broke their stated tolerance");
            }
            Ok(())
        }
        Cmd::Fixtures { check } => fixtures(check),
    }
}
