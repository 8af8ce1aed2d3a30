//! The `slds` command-line tool: fit, infer, sample, segment, compose, convert
//! and describe switching linear dynamic systems. Run `slds --help`.

mod cli;

fn main() {
    std::process::exit(cli::main());
}
