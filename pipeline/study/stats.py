"""Statistics of the studies: correlations with bootstrap intervals, a paired test of
"A drives better than B", and the split of driving-score variance into simulation seed
and training seed. Pure functions over arrays; randomness comes in as a Generator."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

BOOTSTRAP_SAMPLES = 2000
CONFIDENCE = 0.95


def pearson(a: FloatArray, b: FloatArray) -> float:
    """Pearson correlation; NaN when either side is constant or fewer than 3 points."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if len(a) < 3 or np.std(a) == 0.0 or np.std(b) == 0.0:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def ranks(values: FloatArray) -> FloatArray:
    """Average ranks (ties share the mean of their positions), 1-based."""
    values = np.asarray(values, float)
    order = np.argsort(values, kind="stable")
    out = np.empty(len(values))
    sorted_vals = values[order]
    i = 0
    while i < len(values):
        j = i
        while j + 1 < len(values) and sorted_vals[j + 1] == sorted_vals[i]:
            j += 1
        out[order[i : j + 1]] = (i + j) / 2.0 + 1.0
        i = j + 1
    return out


def spearman(a: FloatArray, b: FloatArray) -> float:
    return pearson(ranks(a), ranks(b))


@dataclass(frozen=True, slots=True)
class Interval:
    estimate: float
    low: float
    high: float

    def __str__(self) -> str:
        if np.isnan(self.estimate):
            return "n/a"
        return f"{self.estimate:.2f} [{self.low:.2f}, {self.high:.2f}]"


def bootstrap_mean(values: FloatArray, rng: np.random.Generator,
                   samples: int = BOOTSTRAP_SAMPLES) -> Interval:
    """Percentile bootstrap CI of the mean."""
    values = np.asarray(values, float)
    if len(values) == 0:
        return Interval(float("nan"), float("nan"), float("nan"))
    idx = rng.integers(0, len(values), size=(samples, len(values)))
    means = values[idx].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - CONFIDENCE) / 2, (1 + CONFIDENCE) / 2])
    return Interval(float(values.mean()), float(lo), float(hi))


def bootstrap_correlation(a: FloatArray, b: FloatArray, rng: np.random.Generator,
                          method: str = "pearson", samples: int = BOOTSTRAP_SAMPLES) -> Interval:
    """Percentile bootstrap CI of a correlation, resampling the paired points."""
    fn = pearson if method == "pearson" else spearman
    a, b = np.asarray(a, float), np.asarray(b, float)
    estimate = fn(a, b)
    if np.isnan(estimate):
        return Interval(estimate, float("nan"), float("nan"))
    idx = rng.integers(0, len(a), size=(samples, len(a)))
    stats = np.array([fn(a[i], b[i]) for i in idx])
    stats = stats[~np.isnan(stats)]
    if len(stats) == 0:
        return Interval(estimate, float("nan"), float("nan"))
    lo, hi = np.quantile(stats, [(1 - CONFIDENCE) / 2, (1 + CONFIDENCE) / 2])
    return Interval(estimate, float(lo), float(hi))


def paired_sign_flip_test(ds_a: FloatArray, ds_b: FloatArray, rng: np.random.Generator,
                          samples: int = 10000) -> float:
    """One-sided p-value for "A drives better than B" from paired per-(route, seed) driving
    scores: a sign-flip permutation test on the mean difference. Small p: A is better."""
    d = np.asarray(ds_a, float) - np.asarray(ds_b, float)
    if len(d) == 0:
        return float("nan")
    observed = d.mean()
    signs = rng.choice(np.array([-1.0, 1.0]), size=(samples, len(d)))
    null = (signs * np.abs(d)).mean(axis=1)
    return float((1 + np.sum(null >= observed - 1e-12)) / (samples + 1))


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
