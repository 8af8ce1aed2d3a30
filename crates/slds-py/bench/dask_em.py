"""EM over many short sequences on a Dask LocalCluster with 1 and 2 worker processes.

1000 sequences (default T = 100 frames each) are drawn from a random model
(S = 2, N = M = 4, seeded); EM starts from ``slds.fit(…, iters=1,
restarts=1)``. Timed, best of ``--reps``: in-process ``slds.em`` and
``slds.dask.fit`` on a ``LocalCluster`` of 1 and of 2 single-threaded worker
processes (``RAYON_NUM_THREADS=1`` everywhere, so one worker is one core),
each for ``--iters`` iterations with ``tol=0``. A warm-up fit on each cluster
runs first (imports, first task). Reports seconds per EM iteration (wall
divided by the number of E-steps), the driver's CPU time and the workers'
(``resource.getrusage`` inside each worker), and checks that every model
equals the in-process one to 1e-10 relative.

    python crates/slds-py/bench/dask_em.py [--sequences 1000] [--T 100] [--iters 4] [--reps 2]
"""

from __future__ import annotations

import os

# Before slds (rayon) starts: one thread in this process and in the workers it spawns.
os.environ["RAYON_NUM_THREADS"] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import machine  # noqa: E402
from gpb2_overhead import random_slds  # noqa: E402

import slds  # noqa: E402
import slds.dask  # noqa: E402

FIELDS = ["pi0", "Z", "A", "b", "Q", "mu0", "V0", "C", "d", "R"]


def rel_model(a, b) -> float:
    worst = 0.0
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        worst = max(worst, float(np.max(np.abs(x - y)) / max(np.max(np.abs(y)), 1e-300)))
    return worst


def worker_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequences", type=int, default=1000)
    ap.add_argument("--T", type=int, default=100)
    ap.add_argument("--S", type=int, default=2)
    ap.add_argument("--N", type=int, default=4)
    ap.add_argument("--M", type=int, default=4)
    ap.add_argument("--engine", default="gpb2")
    ap.add_argument("--iters", type=int, default=4)
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--seed", type=int, default=5)
    a = ap.parse_args()
    from distributed import Client, LocalCluster

    truth = random_slds(np.random.default_rng(a.seed), a.S, a.N, a.M)
    seqs = [truth.sample(a.T, seed=1000 + k)[2] for k in range(a.sequences)]
    start = slds.fit(seqs, regimes=a.S, iters=1, restarts=1, seed=a.seed).model
    opts = dict(engine=a.engine, iters=a.iters, tol=0.0)

    rows = {}
    best = (float("inf"), float("inf"))
    for _ in range(a.reps):
        w0, c0 = time.perf_counter(), time.process_time()
        ref = slds.em(start, seqs, **opts)
        best = min(best[0], time.perf_counter() - w0), min(best[1], time.process_time() - c0)
    steps = len(ref.trace)
    rows["in process (slds.em, 1 thread)"] = (best[0] / steps, best[1] / steps, None, None)

    models = {}
    for workers in (1, 2):
        with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                          dashboard_address=None) as cluster, Client(cluster) as client:
            slds.dask.fit(start, seqs[:10], client, iters=1)  # warm-up
            bw = bc = bwc = float("inf")
            for _ in range(a.reps):
                before = client.run(worker_cpu)
                w0, c0 = time.perf_counter(), time.process_time()
                got = slds.dask.fit(start, seqs, client, **opts)
                w, c = time.perf_counter() - w0, time.process_time() - c0
                after = client.run(worker_cpu)
                wc = sum(after[k] - before[k] for k in after)
                if w < bw:
                    bw, bc, bwc = w, c, wc
            if len(got.trace) != steps:
                sys.exit(f"{workers} workers: {len(got.trace)} E-steps, in process {steps}")
            models[workers] = got
            rows[f"Dask, {workers} worker process{'es' if workers > 1 else ''}"] = (
                bw / steps, bc / steps, bwc / steps, bwc / bw)

    diffs = {
        "1 worker vs in process": rel_model(models[1].model, ref.model),
        "2 workers vs in process": rel_model(models[2].model, ref.model),
        "1 vs 2 workers": rel_model(models[1].model, models[2].model),
    }
    print(f"# EM, {a.engine}, {a.sequences} sequences × T = {a.T}, S = {a.S}, N = {a.N}, "
          f"M = {a.M}, {a.iters} iterations ({steps} E-steps), best of {a.reps}")
    print(f"# {json.dumps(machine())}")
    print("| run | wall s/iteration | driver CPU s/iteration | workers' CPU s/iteration | workers busy (CPU/wall) |")
    print("|---|---|---|---|---|")
    for k, (w, c, wc, busy) in rows.items():
        extra = "— | —" if wc is None else f"{wc:.3f} | {busy:.2f}"
        print(f"| {k} | {w:.3f} | {c:.3f} | {extra} |")
    one, two = rows["Dask, 1 worker process"][0], rows["Dask, 2 worker processes"][0]
    print(f"# speed-up 1 → 2 workers (wall): {one / two:.2f}×")
    print(f"# largest relative parameter difference: {json.dumps(diffs)}")
    if max(diffs.values()) > 1e-10:
        sys.exit("models differ by more than 1e-10 relative")


if __name__ == "__main__":
    main()
