"""slds.dask.fit on a distributed.LocalCluster equals the in-process EM."""

import numpy as np
import pytest

import slds

distributed = pytest.importorskip("distributed")
import slds.dask  # noqa: E402


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    import pathlib

    root = pathlib.Path(__file__).resolve().parents[3] / "fixtures" / "cli"
    truth = slds.Model.load(root / "two_regime.json")
    seqs = [truth.sample(40 + 7 * k, seed=100 + k)[2] for k in range(9)]
    start = slds.fit(seqs, regimes=2, iters=1, restarts=1, seed=1).model
    return start, seqs


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as c:
        with distributed.Client(c) as client:
            yield client


def rel(a, b):
    return np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300)


def assert_same_model(a, b, tol=1e-10):
    for name in ["pi0", "Z", "A", "b", "Q", "mu0", "V0", "C", "d", "R"]:
        assert rel(getattr(a, name), getattr(b, name)) <= tol, name


@pytest.mark.parametrize("partitions", [1, 2, 4, 9])
def test_dask_fit_equals_in_process_em(cluster, data, partitions):
    start, seqs = data
    ref = slds.em(start, seqs, iters=8)
    got = slds.dask.fit(start, seqs, cluster, partitions=partitions, iters=8)
    assert got.iterations == ref.iterations
    assert abs(got.objective - ref.objective) <= 1e-10 * abs(ref.objective)
    assert_same_model(got.model, ref.model)
    np.testing.assert_allclose(got.trace, ref.trace, rtol=1e-10)


def test_dask_fit_with_priors_and_other_engine(cluster, data):
    start, seqs = data
    opts = dict(iters=5, engine="viterbi", sticky=3.0, max_spectral_radius=0.99, prior_strength=2.0)
    ref = slds.em(start, seqs, **opts)
    got = slds.dask.fit(start, seqs, cluster, partitions=3, **opts)
    assert_same_model(got.model, ref.model)


def test_dask_fit_refuses_r_with_learned_c(cluster, data):
    start, seqs = data
    with pytest.raises(slds.SldsError, match="learns r only with c and d fixed"):
        slds.dask.fit(start, seqs, cluster, fix="none", iters=2)


def test_dask_errors_name_the_global_sequence(cluster, data):
    start, seqs = data
    bad = [s.copy() for s in seqs]
    bad[6][3, 0] = np.inf
    with pytest.raises(Exception, match="sequence 6"):
        slds.dask.fit(start, bad, cluster, partitions=3, iters=2)


def test_killed_worker_is_retried_and_the_model_is_unchanged(cluster, data, tmp_path):
    start, seqs = data
    ref = slds.em(start, seqs, iters=4)
    marker = tmp_path / "killed"
    got = slds.dask.fit(start, seqs, cluster, partitions=2, iters=4, _fault_file=str(marker))
    assert marker.exists(), "the fault hook did not fire"
    assert_same_model(got.model, ref.model)
