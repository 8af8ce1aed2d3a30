"""Shared helpers of the benchmark scripts: best-of-N timing and the machine line.

Not part of the package and not run in CI (see crates/slds-py/bench/README.md).
"""

from __future__ import annotations

import os
import platform
import time
from typing import Any, Callable, Dict, Tuple


def best_of(reps: int, f: Callable[[], Any]) -> Tuple[float, float, Any]:
    """Run ``f`` ``reps`` times; return (best wall s, best process CPU s, last result).

    CPU time is ``time.process_time`` (all threads of this process), so on a
    machine shared with other jobs it shows what the call itself cost.
    """
    if reps < 1:
        raise ValueError(f"reps must be at least 1, got {reps}")
    wall, cpu, out = float("inf"), float("inf"), None
    for _ in range(reps):
        w0, c0 = time.perf_counter(), time.process_time()
        out = f()
        c, w = time.process_time() - c0, time.perf_counter() - w0
        wall, cpu = min(wall, w), min(cpu, c)
    return wall, cpu, out


def machine() -> Dict[str, Any]:
    """CPU model, core count, load average and Python version of this run."""
    model = platform.processor() or "?"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "cpu": model,
        "cores": os.cpu_count(),
        "load_avg_1m": os.getloadavg()[0],
        "python": platform.python_version(),
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
    }


def random_lgssm(rng, n: int, m: int, radius: float = 0.95):
    """A random stable N × N, M × N linear-Gaussian model (dict of float64 arrays)."""
    import numpy as np

    a = rng.standard_normal((n, n))
    a *= radius / max(abs(np.linalg.eigvals(a)))

    def spd(k, eps):
        b = rng.standard_normal((k, k))
        s = b @ b.T / k + eps * np.eye(k)
        return 0.5 * (s + s.T)

    return {
        "A": a,
        "Q": spd(n, 0.1),
        "C": rng.standard_normal((m, n)),
        "R": spd(m, 0.2),
        "mu0": np.zeros(n),
        "V0": spd(n, 0.5),
    }
