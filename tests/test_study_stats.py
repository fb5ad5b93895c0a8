"""Study statistics against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.study import stats as st


def test_pearson_and_spearman_on_known_cases() -> None:
    x = np.array([1.0, 2.0, 3.0, 4.0])
    assert st.pearson(x, 2 * x + 1) == pytest.approx(1.0)
    assert st.pearson(x, -x) == pytest.approx(-1.0)
    # Monotone but non-linear: Spearman 1, Pearson below 1.
    assert st.spearman(x, x**3) == pytest.approx(1.0)
    assert st.pearson(x, x**3) < 0.99
    assert np.isnan(st.pearson(x, np.ones(4)))


def test_ranks_average_ties() -> None:
    np.testing.assert_array_equal(st.ranks(np.array([10.0, 20.0, 10.0, 30.0])), [1.5, 3, 1.5, 4])


def test_bootstrap_mean_brackets_the_mean_and_is_seeded() -> None:
    values = np.array([40.0, 50.0, 60.0, 70.0, 80.0])
    a = st.bootstrap_mean(values, np.random.default_rng(0))
    b = st.bootstrap_mean(values, np.random.default_rng(0))
    assert a == b
    assert a.estimate == pytest.approx(60.0)
    assert 40.0 <= a.low < 60.0 < a.high <= 80.0


def test_sign_flip_test_detects_a_clear_difference_only() -> None:
    rng = np.random.default_rng(1)
    better = np.full(20, 80.0)
    worse = np.full(20, 50.0)
    assert st.paired_sign_flip_test(better, worse, rng) < 0.01
    assert st.paired_sign_flip_test(worse, better, rng) > 0.99


def test_variance_split_hand_computed() -> None:
    # Two training seeds, three simulation seeds each.
    ds = np.array([[10.0, 12.0, 14.0], [20.0, 22.0, 24.0]])
    split = st.variance_split(ds)
    assert split.simulation_seed == pytest.approx(4.0)  # within-row variance (ddof 1)
    # Row means 12 and 22: variance 50; minus within / n_sim = 4 / 3.
    assert split.training_seed == pytest.approx(50.0 - 4.0 / 3.0)
