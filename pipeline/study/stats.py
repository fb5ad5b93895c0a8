"""Statistics of the studies: correlations with bootstrap intervals, paired tests of "A
drives better than B" and of "validation set A predicts the test better than B", and the
split of driving-score variance into simulation seed and training seed.

``scipy.stats`` computes the correlations (``pearsonr``, ``spearmanr``), the interval of a
mean (``bootstrap``) and the paired permutation test (``permutation_test``). What it lacks
is written here: intervals of a correlation over few checkpoints, where some resamples
tie every point (scipy's ``bootstrap`` then gives no interval at all; here those
resamples are left out), the paired comparison of two correlations with the same test
scores, and the variance split. Pure functions over arrays; randomness comes in as a
Generator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import stats as sps

FloatArray = npt.NDArray[np.float64]

BOOTSTRAP_SAMPLES = 2000
PERMUTATIONS = 9999
CONFIDENCE = 0.95
_QUANTILES = ((1 - CONFIDENCE) / 2, (1 + CONFIDENCE) / 2)


def _degenerate(a: FloatArray, b: FloatArray) -> bool:
    return len(a) < 3 or bool(np.all(a == a[0])) or bool(np.all(b == b[0]))


def pearson(a: FloatArray, b: FloatArray) -> float:
    """Pearson correlation (scipy.stats.pearsonr); NaN when either side is constant or
    there are fewer than 3 points."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if _degenerate(a, b):
        return float("nan")
    return float(sps.pearsonr(a, b).statistic)


def spearman(a: FloatArray, b: FloatArray) -> float:
    """Spearman rank correlation (scipy.stats.spearmanr, ties share their mean rank)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if _degenerate(a, b):
        return float("nan")
    return float(sps.spearmanr(a, b).statistic)


CORRELATIONS = {"pearson": pearson, "spearman": spearman}


@dataclass(frozen=True, slots=True)
class Interval:
    estimate: float
    low: float
    high: float

    def __str__(self) -> str:
        if np.isnan(self.estimate):
            return "n/a"
        if np.isnan(self.low):
            return f"{self.estimate:.2f}"
        return f"{self.estimate:.2f} [{self.low:.2f}, {self.high:.2f}]"


NAN_INTERVAL = Interval(float("nan"), float("nan"), float("nan"))


def bootstrap_mean(values: FloatArray, rng: np.random.Generator,
                   samples: int = BOOTSTRAP_SAMPLES) -> Interval:
    """Percentile bootstrap CI of the mean (scipy.stats.bootstrap)."""
    values = np.asarray(values, float)
    if len(values) == 0:
        return NAN_INTERVAL
    if len(values) == 1 or np.all(values == values[0]):
        return Interval(float(values.mean()), float(values[0]), float(values[0]))
    res = sps.bootstrap((values,), np.mean, n_resamples=samples, confidence_level=CONFIDENCE,
                        method="percentile", rng=rng)
    return Interval(float(values.mean()), float(res.confidence_interval.low),
                    float(res.confidence_interval.high))


def row_correlations(a: FloatArray, b: FloatArray, method: str) -> FloatArray:
    """The correlation of every row pair of a, b (S, n) at once: Pearson, or Pearson of
    the rows' ranks (scipy.stats.rankdata, ties at their mean rank) for Spearman; NaN for
    rows constant on either side."""
    if method == "spearman":
        a, b = sps.rankdata(a, axis=1), sps.rankdata(b, axis=1)
    a = a - a.mean(axis=1, keepdims=True)
    b = b - b.mean(axis=1, keepdims=True)
    norm = np.sqrt((a * a).sum(axis=1) * (b * b).sum(axis=1))
    with np.errstate(invalid="ignore", divide="ignore"):
        out = (a * b).sum(axis=1) / norm
    out[~(norm > 1e-12)] = np.nan
    return np.clip(out, -1.0, 1.0)


def _resample_rows(n: int, rng: np.random.Generator, samples: int) -> npt.NDArray[np.int64]:
    return rng.integers(0, n, size=(samples, n))


def bootstrap_correlation(a: FloatArray, b: FloatArray, rng: np.random.Generator,
                          method: str = "pearson", samples: int = BOOTSTRAP_SAMPLES) -> Interval:
    """Percentile bootstrap CI of a correlation, resampling the paired points (the
    resamples where it is undefined left out)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    estimate = CORRELATIONS[method](a, b)
    if np.isnan(estimate):
        return NAN_INTERVAL
    idx = _resample_rows(len(a), rng, samples)
    stats = row_correlations(a[idx], b[idx], method)
    stats = stats[~np.isnan(stats)]
    if len(stats) == 0:
        return Interval(estimate, float("nan"), float("nan"))
    lo, hi = np.quantile(stats, _QUANTILES)
    return Interval(estimate, float(lo), float(hi))


@dataclass(frozen=True, slots=True)
class Comparison:
    """Correlation of set A minus that of set B with the same test scores: the difference,
    its bootstrap interval, and the one-sided p-value of "A predicts no better than B"."""

    difference: Interval
    p_value: float


def compare_correlations(a: FloatArray, b: FloatArray, test: FloatArray,
                         rng: np.random.Generator, method: str = "spearman",
                         samples: int = BOOTSTRAP_SAMPLES) -> Comparison:
    """Paired bootstrap over checkpoints of corr(A, test) - corr(B, test): both sets were
    driven by the same checkpoints, so each resample draws checkpoints, not sets. Small
    p: A ranks the checkpoints closer to the test than B does."""
    fn = CORRELATIONS[method]
    a, b, test = (np.asarray(x, float) for x in (a, b, test))
    estimate = fn(a, test) - fn(b, test)
    if np.isnan(estimate):
        return Comparison(NAN_INTERVAL, float("nan"))
    idx = _resample_rows(len(a), rng, samples)
    diffs = (row_correlations(a[idx], test[idx], method)
             - row_correlations(b[idx], test[idx], method))
    diffs = diffs[~np.isnan(diffs)]
    if len(diffs) == 0:
        return Comparison(Interval(estimate, float("nan"), float("nan")), float("nan"))
    lo, hi = np.quantile(diffs, _QUANTILES)
    p = float((1 + np.sum(diffs <= 1e-12)) / (len(diffs) + 1))
    return Comparison(Interval(float(estimate), float(lo), float(hi)), p)


def paired_sign_flip_test(ds_a: FloatArray, ds_b: FloatArray, rng: np.random.Generator,
                          samples: int = PERMUTATIONS) -> float:
    """One-sided p-value for "A drives better than B" from paired per-(route, seed) driving
    scores: scipy's paired permutation test (signs of the differences flipped) of the mean
    difference. Small p: A is better."""
    a, b = np.asarray(ds_a, float), np.asarray(ds_b, float)
    if len(a) == 0:
        return float("nan")
    if np.all(a == b):
        return 1.0
    res = sps.permutation_test((a, b), lambda x, y, axis: np.mean(x - y, axis=axis),
                               permutation_type="samples", alternative="greater",
                               n_resamples=samples, vectorized=True, rng=rng)
    return float(res.pvalue)


@dataclass(frozen=True, slots=True)
class VarianceSplit:
    """DS variance [DS^2] between training seeds (of their means over simulation seeds) and
    within a training seed across simulation seeds (pooled)."""

    training_seed: float
    simulation_seed: float
    total: float


def variance_split(ds: FloatArray) -> VarianceSplit:
    """ds (n_training_seeds, n_simulation_seeds): one-way random-effects split with the
    standard ANOVA estimators (a negative between-component is reported as 0)."""
    ds = np.asarray(ds, float)
    n_train, n_sim = ds.shape
    within = float(ds.var(axis=1, ddof=1).mean()) if n_sim > 1 else 0.0
    between_means = float(ds.mean(axis=1).var(ddof=1)) if n_train > 1 else 0.0
    between = max(0.0, between_means - within / n_sim)
    return VarianceSplit(training_seed=between, simulation_seed=within, total=between + within)
