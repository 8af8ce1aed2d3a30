//! Best-of-`reps` wall and CPU time of one engine call, the same call that
//! `slds.infer(model, y, engine=…)` makes from Python: the Rust side of the
//! binding-overhead benchmark (`crates/slds-py/bench/gpb2_overhead.py` runs
//! both on the same files). CPU time is this thread's run time from
//! `/proc/thread-self/schedstat`.
//!
//! `cargo run --release -p slds --example infer_timing -- MODEL SEQUENCE [ENGINE] [REPS]`
//! (`ENGINE` default `gpb2`, `REPS` default 5). Prints one JSON line:
//! `{"engine", "T", "reps", "best_wall_s", "best_cpu_s", "objective"}`.
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use slds::infer::{AnyEngine, Engine};

fn cpu_s() -> f64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|v| v.parse().ok()))
        .map_or(f64::NAN, |ns: u64| ns as f64 * 1e-9)
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 2 || args.len() > 4 {
        bail!("usage: infer_timing MODEL SEQUENCE [ENGINE] [REPS]");
    }
    let model_path = PathBuf::from(&args[0]);
    let seq_path = PathBuf::from(&args[1]);
    let engine = args.get(2).map_or("gpb2", String::as_str);
    let reps: usize = match args.get(3) {
        Some(r) => r
            .parse()
            .with_context(|| format!("REPS: not a count: {r:?}"))?,
        None => 5,
    };
    if reps == 0 {
        bail!("REPS must be at least 1");
    }
    let model = slds::learn::load_model(&model_path)
        .with_context(|| format!("model {}", model_path.display()))?;
    let y = slds::io::read_sequence(&seq_path)
        .with_context(|| format!("sequence {}", seq_path.display()))?;
    let eng = AnyEngine::from_name(engine)?;
    let (mut wall, mut cpu, mut objective) = (f64::INFINITY, f64::INFINITY, f64::NAN);
    for _ in 0..reps {
        let (w0, c0) = (Instant::now(), cpu_s());
        let post = eng.infer(&model, y.view())?;
        objective = post.objective;
        // Freeing the posterior is part of the call's cost from Python too
        // (numpy frees the arrays it was handed), so it is timed here as well.
        drop(std::hint::black_box(post));
        let (w, c) = (w0.elapsed().as_secs_f64(), cpu_s() - c0);
        wall = wall.min(w);
        cpu = cpu.min(c);
    }
    println!(
        "{}",
        serde_json::json!({
            "engine": engine,
            "T": y.nrows(),
            "reps": reps,
            "best_wall_s": wall,
            "best_cpu_s": cpu,
            "objective": objective,
        })
    );
    Ok(())
}
