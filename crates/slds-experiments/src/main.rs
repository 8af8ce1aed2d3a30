//! The binary behind `cargo xtask paper | track | check-engines | fixtures`.
//!
//! Run it through `cargo xtask`, which first makes sure the system
//! BLAS/LAPACK is installed.

use anyhow::Result;
use clap::{Parser, Subcommand};
use std::path::PathBuf;

mod data;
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
        /// Directory of labelled motion capture (with labels.tsv); default: the built-in synthetic corpus.
        #[arg(long)]
        data: Option<PathBuf>,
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
    },
    /// The tracking experiment alone.
    Track {
        #[arg(long)]
        data: Option<PathBuf>,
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
    },
    /// Regenerate the committed fixtures (or, with --check, verify them).
    Fixtures {
        #[arg(long)]
        check: bool,
    },
}

/// Regenerates (or, with `check`, compares) the committed fixtures from
/// `slds::fixtures::generate`. Paths are relative to the workspace root.
fn fixtures(check: bool) -> Result<()> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let mut stale = Vec::new();
    for (rel, want) in slds::fixtures::generate() {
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

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.cmd {
        Cmd::Paper {
            data,
            out,
            seed,
            quick,
            verify,
        } => {
            let args = paper::PaperArgs {
                data,
                out,
                seed,
                quick,
                verify,
            };
            paper::run(&args)?;
            Ok(())
        }
        Cmd::Track { data, out, seed } => paper::track_only(data.as_deref(), &out, seed),
        Cmd::CheckEngines { short, seed } => {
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
            if failed > 0 {
                anyhow::bail!("{failed} engine comparison(s) broke their stated tolerance");
            }
            Ok(())
        }
        Cmd::Fixtures { check } => fixtures(check),
    }
}
