"""slds's one-regime smoother against dynamax's jit-compiled ``lgssm_smoother``.

Same arrays, same process, float64 in both (``jax_enable_x64``): a random
stable model with N = M = 8 and T = 10^5 observations drawn by ``slds``. Reports
best-of-N wall and process CPU time per step of ``slds.kalman_smoother``,
``slds.infer(…, engine="kalman")`` and ``jax.jit(lgssm_smoother)`` (after one
compiling call, timed separately; its outputs are waited for with
``block_until_ready`` and left as jax arrays), and the largest relative
differences of the smoothed means, covariances and log-likelihood.

Needs the slds wheel, ``jax[cpu]`` and ``dynamax`` in one environment::

    python crates/slds-py/bench/kalman_vs_dynamax.py [--T 100000] [--reps 5]
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import best_of, machine, random_lgssm  # noqa: E402

import slds  # noqa: E402


def rel(a, b) -> float:
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--T", type=int, default=100_000)
    ap.add_argument("--N", type=int, default=8)
    ap.add_argument("--M", type=int, default=8)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()

    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    from dynamax.linear_gaussian_ssm import lgssm_smoother
    from dynamax.linear_gaussian_ssm.inference import make_lgssm_params

    p = random_lgssm(np.random.default_rng(a.seed), a.N, a.M)
    model = slds.Model.from_arrays(
        pi0=[1.0], Z=[[1.0]], A=[p["A"]], Q=[p["Q"]], C=p["C"], R=p["R"],
        mu0=[p["mu0"]], V0=[p["V0"]],
    )
    _, _, y = model.sample(a.T, seed=a.seed)
    kw = {k: p[k] for k in ["A", "Q", "C", "R", "mu0", "V0"]}

    w_s, c_s, (means, covs, ll) = best_of(a.reps, lambda: slds.kalman_smoother(y, **kw))
    w_i, c_i, post = best_of(a.reps, lambda: slds.infer(model, y, engine="kalman"))

    params = make_lgssm_params(
        jnp.asarray(p["mu0"]), jnp.asarray(p["V0"]), jnp.asarray(p["A"]),
        jnp.asarray(p["Q"]), jnp.asarray(p["C"]), jnp.asarray(p["R"]),
    )
    yj = jnp.asarray(y)
    smoother = jax.jit(lgssm_smoother)

    def run_dynamax():
        out = smoother(params, yj)
        jax.block_until_ready(out)
        return out

    w_c, c_c, _ = best_of(1, run_dynamax)  # the first call compiles
    w_d, c_d, dp = best_of(a.reps, run_dynamax)

    check = {
        "means_rel": rel(means, np.asarray(dp.smoothed_means)),
        "covs_rel": rel(covs, np.asarray(dp.smoothed_covariances)),
        "loglik_rel": abs(ll - float(dp.marginal_loglik)) / abs(float(dp.marginal_loglik)),
        "infer_kalman_means_rel": rel(post.state_mean, means),
    }
    us = 1e6 / a.T
    rows = {
        "slds.kalman_smoother": (w_s * us, c_s * us),
        "slds.infer(engine='kalman')": (w_i * us, c_i * us),
        "dynamax jit(lgssm_smoother)": (w_d * us, c_d * us),
    }
    print(f"# one-regime smoother, N = {a.N}, M = {a.M}, T = {a.T}, best of {a.reps}")
    print(f"# {json.dumps(machine())}")
    print(f"# jax {jax.__version__}, first dynamax call (compile + run) {w_c:.2f} s wall, {c_c:.2f} s CPU")
    print("| call | wall µs/step | CPU µs/step |")
    print("|---|---|---|")
    for k, (w, c) in rows.items():
        print(f"| {k} | {w:.2f} | {c:.2f} |")
    print(f"# agreement (max |Δ| / max |dynamax|): {json.dumps(check)}")
    if check["means_rel"] > 1e-6:
        sys.exit(f"smoothed means differ from dynamax by {check['means_rel']:.3g} relative")


if __name__ == "__main__":
    main()
