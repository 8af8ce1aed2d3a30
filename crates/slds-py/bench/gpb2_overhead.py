"""The binding's overhead: GPB2 from Python against the same Rust call.

A random model with S = 4 regimes, N = M = 8 (seeded) and T = 10^4 frames drawn
from it are written to a temporary directory (JSON model, NPY sequence); then,
in alternating rounds, ``slds.infer(model, y, engine="gpb2")`` is timed here and
the Rust example ``infer_timing`` (``examples/infer_timing.rs``: the same
``AnyEngine::infer`` call on the same files, built with
``cargo build --release -p slds --example infer_timing``) is timed in its own
process. Reports best-of wall and CPU time per step of both and checks that
the two objectives are equal.

    python crates/slds-py/bench/gpb2_overhead.py [--T 10000] [--reps 3] [--rounds 3]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import best_of, machine, random_lgssm  # noqa: E402

import slds  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[3]


def random_slds(rng, s: int, n: int, m: int) -> "slds.Model":
    regs = [random_lgssm(rng, n, m, radius=0.9) for _ in range(s)]
    z = np.full((s, s), 0.1 / (s - 1)) + np.eye(s) * (0.9 - 0.1 / (s - 1))
    return slds.Model.from_arrays(
        pi0=np.full(s, 1.0 / s),
        Z=z,
        A=np.stack([r["A"] for r in regs]),
        b=0.5 * rng.standard_normal((s, n)),
        Q=np.stack([r["Q"] for r in regs]),
        C=regs[0]["C"],
        R=regs[0]["R"],
        mu0=np.zeros((s, n)),
        V0=np.stack([r["V0"] for r in regs]),
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--T", type=int, default=10_000)
    ap.add_argument("--S", type=int, default=4)
    ap.add_argument("--N", type=int, default=8)
    ap.add_argument("--M", type=int, default=8)
    ap.add_argument("--engine", default="gpb2")
    ap.add_argument("--reps", type=int, default=3, help="calls per round (best of)")
    ap.add_argument("--rounds", type=int, default=3, help="alternating Python / Rust rounds")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--rust-bin", default=str(ROOT / "target/release/examples/infer_timing"))
    a = ap.parse_args()
    if not os.path.exists(a.rust_bin):
        sys.exit(f"{a.rust_bin} not found: run `cargo build --release -p slds --example infer_timing`")

    model = random_slds(np.random.default_rng(a.seed), a.S, a.N, a.M)
    _, _, y = model.sample(a.T, seed=a.seed)
    with tempfile.TemporaryDirectory() as d:
        mpath, ypath = os.path.join(d, "model.json"), os.path.join(d, "y.npy")
        model.save(mpath)
        np.save(ypath, y)
        model = slds.Model.load(mpath)  # exactly the model the Rust side reads
        py_w = py_c = rs_w = rs_c = float("inf")
        for _ in range(a.rounds):
            w, c, post = best_of(a.reps, lambda: slds.infer(model, y, engine=a.engine))
            py_w, py_c = min(py_w, w), min(py_c, c)
            out = subprocess.run(
                [a.rust_bin, mpath, ypath, a.engine, str(a.reps)],
                check=True, capture_output=True, text=True,
            )
            r = json.loads(out.stdout)
            rs_w, rs_c = min(rs_w, r["best_wall_s"]), min(rs_c, r["best_cpu_s"])
    us = 1e6 / a.T
    print(f"# {a.engine}, S = {a.S}, N = {a.N}, M = {a.M}, T = {a.T}, "
          f"best of {a.rounds} rounds × {a.reps} calls")
    print(f"# {json.dumps(machine())}")
    print("| call | wall µs/step | CPU µs/step |")
    print("|---|---|---|")
    print(f"| Python slds.infer | {py_w * us:.2f} | {py_c * us:.2f} |")
    print(f"| Rust AnyEngine::infer (examples/infer_timing) | {rs_w * us:.2f} | {rs_c * us:.2f} |")
    print(f"# overhead: wall {100 * (py_w / rs_w - 1):+.1f} %, CPU {100 * (py_c / rs_c - 1):+.1f} %")
    same = post.objective == r["objective"]
    print(f"# objectives: Python {post.objective!r}, Rust {r['objective']!r}, equal: {same}")
    if not same:
        sys.exit("the Python and Rust objectives differ")


if __name__ == "__main__":
    main()
