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


def test_spearman_shares_tied_ranks() -> None:
    # ranks 1.5, 3, 1.5, 4 against 1, 2, 3, 4: Pearson of the ranks
    x = np.array([10.0, 20.0, 10.0, 30.0])
    expected = np.corrcoef([1.5, 3.0, 1.5, 4.0], [1.0, 2.0, 3.0, 4.0])[0, 1]
    assert st.spearman(x, np.arange(4.0)) == pytest.approx(expected)


def test_a_set_that_ranks_like_the_test_beats_a_noisy_one() -> None:
    rng = np.random.default_rng(2)
    test = np.linspace(0.0, 90.0, 12)
    close = test + rng.normal(0.0, 3.0, 12)  # ranks nearly as the test
    noisy = rng.permutation(test)  # no relation
    better = st.compare_correlations(close, noisy, test, np.random.default_rng(0))
    assert better.difference.estimate > 0.5 and better.p_value < 0.05
    assert better.difference.low > 0.0
    worse = st.compare_correlations(noisy, close, test, np.random.default_rng(0))
    assert worse.p_value > 0.9
    same = st.compare_correlations(close, close, test, np.random.default_rng(0))
    assert same.difference.estimate == 0.0


def test_correlation_interval_survives_tied_resamples() -> None:
    # 4 checkpoints, two tied: many resamples are constant on one side
    a, b = np.array([0.0, 0.0, 10.0, 20.0]), np.array([1.0, 2.0, 3.0, 9.0])
    interval = st.bootstrap_correlation(a, b, np.random.default_rng(0), "spearman")
    assert not np.isnan(interval.low) and interval.low <= interval.estimate <= interval.high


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
