"""Beyond the paper: how much validation signal each CPU-minute buys.

The paper compares six fixed validation sets. A finished study holds more: the driving
score of every checkpoint on every (route, simulation seed) of every validation set and
what each cost. A validation design is a route kind with a number of routes and of seeds;
its signal is the rank correlation (Spearman) between the checkpoints' mean DS on such a
design and their test DS, estimated by drawing the design's routes and seeds from those
the study drove (without replacement, ``DRAWS`` times); its cost the CPU-minutes per
checkpoint those drives took. ``frontier`` tabulates every design; ``advise`` picks the
best one a budget affords.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.errors import PipelineError
from pipeline.study import stats as st

DRAWS = 200
TEST = "Test"
EXPERT = "expert"
FRONTIER_FILE = "frontier.csv"


def _route_counts(available: int) -> list[int]:
    """1, 2, 3, 5, 8, ... up to every route: the designs tried per kind."""
    counts, n = [], 1
    while n < available:
        counts.append(n)
        n = max(n + 1, round(n * 1.6))
    return [*counts, available]


def cells(routes: pd.DataFrame, kinds: Mapping[str, str]) -> pd.DataFrame:
    """One row per (checkpoint, validation route, simulation seed): run, epoch, kind,
    route_id, sim_seed, driving_score, cpu_s. Subsets (80T of 160T, ...) are the same
    drives as their parent's and appear once."""
    rows = routes[(routes.eval_set != TEST) & (routes.run != EXPERT)].copy()
    rows["parent"] = rows.route_id.str.split("::", n=1).str[0]
    rows["kind"] = rows.parent.map(kinds)
    rows = rows.dropna(subset=["kind"])
    if "cpu_s" not in rows:
        rows["cpu_s"] = np.nan
    return rows.drop_duplicates(["run", "epoch", "route_id", "sim_seed"])[
        ["run", "epoch", "kind", "route_id", "sim_seed", "driving_score", "cpu_s"]]


def frontier(routes: pd.DataFrame, evals: pd.DataFrame, kinds: Mapping[str, str],
             rng: np.random.Generator, draws: int = DRAWS) -> pd.DataFrame:
    """Every design (kind, routes, seeds) with its expected Spearman with the test over
    the checkpoints, a 90 % range over the draws, and its CPU-minutes per checkpoint."""
    test = (evals[(evals.eval_set == TEST) & (evals.run != EXPERT)]
            .groupby(["run", "epoch"]).driving_score.mean())
    table = cells(routes, kinds)
    out = []
    for kind, group in table.groupby("kind", sort=True):
        ds = group.pivot_table(index=["run", "epoch"], columns=["route_id", "sim_seed"],
                               values="driving_score")
        ds = ds.loc[ds.index.intersection(test.index)].dropna(axis=1)
        if len(ds) < 3 or ds.shape[1] == 0:
            continue
        target = test.loc[ds.index].to_numpy()
        cost = (group.groupby(["route_id", "sim_seed"]).cpu_s.mean() / 60.0).reindex(ds.columns)
        seeds_of: dict[str, list[int]] = {}
        for route_id, seed in ds.columns:
            seeds_of.setdefault(route_id, []).append(seed)
        for n_seeds in range(1, max(len(v) for v in seeds_of.values()) + 1):
            pool = [r for r, seeds in seeds_of.items() if len(seeds) >= n_seeds]
            for n_routes in _route_counts(len(pool)):
                scores, minutes = [], []
                for _ in range(draws):
                    chosen = rng.choice(len(pool), size=n_routes, replace=False)
                    columns = []
                    for i in chosen:
                        seeds = seeds_of[pool[i]]
                        picked = rng.choice(len(seeds), size=n_seeds, replace=False)
                        columns += [(pool[i], seeds[k]) for k in picked]
                    scores.append(ds[columns].to_numpy().mean(axis=1))
                    minutes.append(float(cost[columns].sum()))
                values = st.row_correlations(np.array(scores),
                                             np.tile(target, (draws, 1)), "spearman")
                values = values[~np.isnan(values)]
                low, high = (np.quantile(values, [0.05, 0.95]) if len(values)
                             else (np.nan, np.nan))
                out.append({"kind": kind, "routes": n_routes, "seeds": n_seeds,
                            "spearman": float(values.mean()) if len(values) else np.nan,
                            "spearman_p05": float(low), "spearman_p95": float(high),
                            "cpu_minutes": float(np.nanmean(minutes)),
                            "checkpoints": len(ds)})
    return pd.DataFrame(out, columns=list(FRONTIER_COLUMNS))


FRONTIER_COLUMNS = ("kind", "routes", "seeds", "spearman", "spearman_p05", "spearman_p95",
                    "cpu_minutes", "checkpoints")


def read_frontier(path: Path) -> pd.DataFrame:
    """A study's frontier.csv, with its columns and numbers; PipelineError naming the file
    otherwise."""
    try:
        table = pd.read_csv(path)
    except (OSError, ValueError) as exc:  # pandas' parser errors are ValueErrors
        raise PipelineError(f"{path} is unreadable: {exc}") from None
    missing = [c for c in FRONTIER_COLUMNS if c not in table.columns]
    if missing:
        raise PipelineError(f"{path} is not a study's frontier: it lacks {', '.join(missing)}")
    numbers = [c for c in FRONTIER_COLUMNS if c != "kind"]
    if not all(pd.api.types.is_numeric_dtype(table[c]) for c in numbers):
        raise PipelineError(f"{path} is corrupt: a column of {', '.join(numbers)} holds text")
    if table[["routes", "seeds", "checkpoints"]].isna().any().any():
        raise PipelineError(f"{path} is corrupt: routes, seeds and checkpoints need numbers")
    return table


def advise(table: pd.DataFrame, budget_cpu_min: float) -> pd.Series | None:
    """The design with the highest expected Spearman that costs at most the budget per
    checkpoint (the cheaper on a tie); None when none does."""
    within = table[(table.cpu_minutes <= budget_cpu_min) & table.spearman.notna()]
    if within.empty:
        return None
    best = within.sort_values(["spearman", "cpu_minutes"], ascending=[False, True])
    return best.iloc[0]


def plot_frontier(table: pd.DataFrame, path, title: str) -> None:
    """Expected Spearman against CPU-minutes per checkpoint, one line per route kind and
    number of seeds, with the 90 % range of the draws."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from networks.render import save_figure

    fig, ax = plt.subplots(figsize=(7, 4.2))
    colours = {"tiny": "tab:orange", "short": "tab:blue", "long": "tab:green"}
    for (kind, seeds), group in table.groupby(["kind", "seeds"], sort=True):
        group = group.sort_values("cpu_minutes")
        style = "-" if seeds == 1 else "--"
        ax.plot(group.cpu_minutes, group.spearman, style, marker="o", ms=3,
                color=colours.get(kind), label=f"{kind}, {seeds} seed{'s' if seeds > 1 else ''}")
        ax.fill_between(group.cpu_minutes, group.spearman_p05, group.spearman_p95,
                        color=colours.get(kind), alpha=0.12)
    drawn = table[table.spearman.notna() & (table.cpu_minutes > 0)]
    if drawn.empty:  # every checkpoint scored the same on the test: no rank to correlate
        ax.text(0.5, 0.5, "no design has a Spearman: the test gave every checkpoint\n"
                "the same score", transform=ax.transAxes, ha="center", va="center")
        ax.set_xlabel("CPU-minutes per checkpoint")
        ax.set_ylabel("Spearman with the test DS")
        ax.set_ylim(-1.0, 1.0)
        ax.set_xticks([])
        ax.set_title(title)
        fig.tight_layout()
        save_figure(fig, path, 120)
        return
    ax.set_xscale("log")
    from matplotlib.ticker import FuncFormatter

    # plain numbers, not powers of ten; between decades only 2 and 5 (all nine crowd)
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.xaxis.set_minor_formatter(FuncFormatter(
        lambda v, _: f"{v:g}" if f"{v:.0e}"[0] in "25" else ""))
    ax.set_xlabel("CPU-minutes per checkpoint")
    ax.set_ylabel("Spearman with the test DS")
    ax.set_ylim(-1.0, 1.0)
    ax.axhline(0.0, color="grey", lw=0.8)
    ax.grid(alpha=0.3, which="both")
    ax.set_title(title)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    save_figure(fig, path, 120)
