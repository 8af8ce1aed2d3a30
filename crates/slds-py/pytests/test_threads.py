"""Two Python threads calling infer at once run in parallel (the GIL is released)."""

import threading
import time

import numpy as np

import slds


def test_two_threads_run_in_parallel_and_agree(fixtures):
    m = slds.Model.load(fixtures / "two_regime.json")
    _, _, y = m.sample(200000, seed=5)
    ref = slds.infer(m, y, engine="gpb2")
    t0 = time.perf_counter()
    slds.infer(m, y, engine="gpb2")
    one = time.perf_counter() - t0

    results = [None, None]
    lock = threading.Lock()

    def work(k):
        results[k] = slds.infer(m, y, engine="gpb2")

    # A Python thread that keeps counting while both infer calls run: it can
    # only make progress if the GIL is released during the Rust computation.
    ticks = [0]
    stop = threading.Event()

    def ticker():
        while not stop.is_set():
            with lock:
                ticks[0] += 1
            time.sleep(0.001)

    tk = threading.Thread(target=ticker)
    tk.start()
    ts = [threading.Thread(target=work, args=(k,)) for k in range(2)]
    t0 = time.perf_counter()
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    both = time.perf_counter() - t0
    stop.set()
    tk.join()
    for r in results:
        assert r.objective == ref.objective
        np.testing.assert_array_equal(r.switch_marginals, ref.switch_marginals)
        np.testing.assert_array_equal(r.state_mean, ref.state_mean)
    # The ticker kept running during the calls: with the GIL held by Rust it
    # could not tick at all until they returned (a handful of ticks between calls).
    assert ticks[0] >= 20, (ticks[0], both)
    print(f"one call {one:.3f} s, two threads {both:.3f} s, ticks {ticks[0]}")
