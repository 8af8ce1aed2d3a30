"""slds.fit(prior_cv=…, prior_cv_folds=…) is `slds fit --prior-cv GRID --prior-cv-folds K`."""

import re
import subprocess

import numpy as np
import pytest

import slds

FIELDS = ["pi0", "Z", "A", "b", "Q", "mu0", "V0", "C", "d", "R"]


def thirds(fixtures, tmp_path):
    """The fixture's sequence cut into three CSV files (and their arrays)."""
    lines = (fixtures / "two_regime.csv").read_text().splitlines()
    header, rows = lines[0], lines[1:]
    paths, arrays = [], []
    for k in range(3):
        part = rows[k * len(rows) // 3:(k + 1) * len(rows) // 3]
        p = tmp_path / f"part{k}.csv"
        p.write_text(header + "\n" + "\n".join(part) + "\n")
        paths.append(p)
        arrays.append(np.loadtxt(p, delimiter=",", skiprows=1, ndmin=2))
    return paths, arrays


def test_fit_prior_cv_matches_cli_exactly(cli, fixtures, tmp_path):
    paths, seqs = thirds(fixtures, tmp_path)
    grid = [0.0, 10.0, 1000.0]
    out = tmp_path / "cv.json"
    r = subprocess.run(
        [cli, "fit", *map(str, paths), "--restarts", "2", "--iters", "4", "--seed", "1",
         "--prior-cv", ",".join(map(str, grid)), "--prior-cv-folds", "3", "--out", str(out)],
        capture_output=True, text=True,
    )
    assert r.returncode == 0, r.stderr
    m = re.search(r"prior cross-validation .* over (\d+) frames\): (.*); chosen κ = (\S+)", r.stderr)
    assert m, r.stderr
    frames, chosen = int(m.group(1)), float(m.group(3))
    cli_scores = [float(pair.split()[1]) for pair in m.group(2).split(", ")]
    ref = slds.Model.load(out)

    got = slds.fit(seqs, regimes=2, restarts=2, iters=4, seed=1, prior_cv=grid, prior_cv_folds=3)
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(got.model, name), getattr(ref, name), err_msg=name)
    cv = got.prior_cv
    assert cv["grid"] == grid
    assert cv["chosen"] == chosen and cv["frames"] == frames
    # the CLI prints the scores with 6 decimals
    np.testing.assert_allclose(cv["scores"], cli_scores, rtol=0, atol=5e-7)
    assert np.argmax(cv["scores"]) == grid.index(chosen)
    # and without prior_cv there is no record of it
    assert slds.fit(seqs, regimes=2, restarts=1, iters=1).prior_cv is None


def test_fit_prior_cv_equals_the_explicit_strength(fixtures, tmp_path):
    _, seqs = thirds(fixtures, tmp_path)
    got = slds.fit(seqs, restarts=1, iters=3, prior_cv=[0.0, 5.0, 50.0], prior_cv_folds=3)
    k = got.prior_cv["chosen"]
    explicit = {} if k == 0 else dict(prior_strength=k, q_prior_strength=k, r_prior_strength=k,
                                      prior_mean="pooled")
    ref = slds.fit(seqs, restarts=1, iters=3, **explicit)
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(got.model, name), getattr(ref.model, name), err_msg=name)


@pytest.mark.parametrize(
    "kwargs, words",
    [
        (dict(prior_cv=[1.0, 10.0], prior_strength=3.0), ["prior_cv", "prior_strength"]),
        (dict(prior_cv=[1.0, 10.0], r_prior_strength=1.0), ["prior_cv", "r_prior_strength"]),
        (dict(prior_cv=[]), ["prior_cv", "at least one"]),
        (dict(prior_cv=[1.0, -1.0]), ["prior_cv", "-1"]),
        (dict(prior_cv=[1.0], prior_cv_folds=1), ["prior_cv_folds", "at least 2"]),
        (dict(prior_cv=[1.0], prior_cv_folds=4), ["prior_cv"]),  # 3 sequences, 4 folds
    ],
)
def test_fit_prior_cv_bad_options(fixtures, tmp_path, kwargs, words):
    _, seqs = thirds(fixtures, tmp_path)
    with pytest.raises(ValueError) as e:
        slds.fit(seqs, restarts=1, iters=1, **kwargs)
    msg = str(e.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, msg
    with pytest.raises(TypeError):
        slds.fit(seqs, restarts=1, iters=1, prior_cv="1,10")
