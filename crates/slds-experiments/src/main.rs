//! The binary behind `cargo xtask paper | track | check-engines | fixtures`.
//!
//! Run it through `cargo xtask`, which first makes sure the system
//! BLAS/LAPACK is installed.

use anyhow::Result;
use clap::{Parser, Subcommand};
use std::path::PathBuf;

#[derive(Parser)]
#[command(name = "slds-experiments", about = "slds experiments (run through `cargo xtask`)")]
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
    },
    /// Regenerate the committed fixtures (or, with --check, verify them).
    Fixtures {
        #[arg(long)]
        check: bool,
    },
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.cmd {
        Cmd::Paper { data, out, .. } => {
            let source = match &data {
                Some(d) => format!("motion capture in {}", d.display()),
                None => "the built-in SYNTHETIC corpus".to_string(),
            };
            println!("paper: data: {source}; report directory {}", out.display());
            println!("paper: not yet implemented: the experiments of paper §5 need slds-infer, slds-learn and slds-figure, which are still being built. Nothing was run and no report was written.");
            Ok(())
        }
        Cmd::Track { .. } => {
            println!("track: not yet implemented (needs slds-figure part 2). Nothing was run.");
            Ok(())
        }
        Cmd::CheckEngines { .. } => {
            println!("check-engines: not yet implemented (the SLDS engines of slds-infer are still being built). Nothing was checked.");
            Ok(())
        }
        Cmd::Fixtures { .. } => {
            println!("fixtures: there are no generated fixtures yet.");
            Ok(())
        }
    }
}
