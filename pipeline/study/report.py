"""The study report: the paper's figures and tables, plus intervals and tests, from tables
of evaluation results. Pure over pandas frames except for the files it writes.

Inputs (one row each):
    evals  run, train_set, train_seed, epoch, eval_set, sim_seed, driving_score,
           route_completion, infraction_score, and rate columns named ``per_km.*``
           (the expert has run == train_set == "expert", epoch -1)
    routes run, epoch, eval_set, sim_seed, route_id, driving_score
    losses run, epoch, val_loss
    cost   eval_set, cpu_minutes (validation cost per checkpoint)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.study import stats as st
from pipeline.study.frontier import DRAWS, FRONTIER_FILE, frontier, plot_frontier

TEST = "Test"
EXPERT = "expert"
SELECTION_SET = "22S1 (R1)"  # the paper selects Tab. 5's checkpoints on 22S,1 (Sec. 5.3)
PAPER_RIVALS = ("160T", "12L", "11S")  # the sets the paper finds the short set beats


@dataclass(frozen=True, slots=True)
class StudyTables:
    evals: pd.DataFrame
    routes: pd.DataFrame
    losses: pd.DataFrame
    cost: pd.DataFrame
    train_sets: pd.DataFrame  # Tab. 1: name, images, routes, shares
    eval_sets: pd.DataFrame  # Tab. 2: name, routes, kind, shares


def curve(evals: pd.DataFrame, run: str, eval_set: str) -> pd.Series:
    """DS per epoch of one run on one set, the mean over its simulation seeds (the test
    set's several runs; a validation set re-run under another seed is a set of its own)."""
    rows = evals[(evals.run == run) & (evals.eval_set == eval_set)]
    return rows.groupby("epoch").driving_score.mean().sort_index()


def selected_epoch(evals: pd.DataFrame, losses: pd.DataFrame, run: str, by: str) -> int:
    """The epoch a criterion picks: a validation set's best DS (earliest on ties), 'last',
    or 'loss' (lowest validation loss among the validated epochs)."""
    epochs = curve(evals, run, TEST).index
    if by == "last":
        return int(epochs.max())
    if by == "loss":
        loss = losses[(losses.run == run) & losses.epoch.isin(epochs)].set_index("epoch").val_loss
        return int(loss.idxmin())
    scores = curve(evals, run, by)
    return int(scores[scores == scores.max()].index.min())


def test_ds(evals: pd.DataFrame, run: str, epoch: int) -> float:
    rows = evals[(evals.run == run) & (evals.eval_set == TEST) & (evals.epoch == epoch)]
    return float(rows.driving_score.mean())


def checkpoint_table(evals: pd.DataFrame, runs: Sequence[str],
                     sets: Sequence[str]) -> pd.DataFrame:
    """One row per tested checkpoint of ``runs``: run, epoch, and its DS on every set in
    ``sets`` and on the test set (the test's simulation seeds averaged)."""
    frames = []
    for run in runs:
        test = curve(evals, run, TEST)
        frame = pd.DataFrame({name: curve(evals, run, name).reindex(test.index)
                              for name in sets})
        frame[TEST] = test
        frame.insert(0, "run", run)
        frames.append(frame.rename_axis("epoch").reset_index())
    return pd.concat(frames, ignore_index=True)


def correlation_matrix(evals: pd.DataFrame, losses: pd.DataFrame, runs: Sequence[str],
                       sets: Sequence[str]) -> pd.DataFrame:
    """Fig. 5: Pearson above the diagonal, Spearman below, one point per checkpoint of
    ``runs`` (the paper's figure takes one run's epochs)."""
    points = checkpoint_table(evals, runs, sets)
    frame = points[[*sets, TEST]].assign(
        Loss=points.merge(losses, on=["run", "epoch"], how="left").val_loss.to_numpy())
    names = list(frame.columns)
    out = pd.DataFrame(np.eye(len(names)), index=names, columns=names)
    for i, a in enumerate(names):
        for j, b in enumerate(names):
            if i < j:
                out.loc[a, b] = st.pearson(frame[a].to_numpy(), frame[b].to_numpy())
            elif i > j:
                out.loc[a, b] = st.spearman(frame[a].to_numpy(), frame[b].to_numpy())
    return out


def tab3(evals: pd.DataFrame, runs: Sequence[str], sets: Sequence[str],
         rng: np.random.Generator, method: str = "pearson") -> pd.DataFrame:
    """Correlation (``method``) of each validation set's DS with the test DS over the
    checkpoints of each run, and of all runs pooled (the column with the most power), with
    95 % bootstrap CIs."""
    points = checkpoint_table(evals, runs, sets)
    groups = {**{run: points[points.run == run] for run in runs}, "all runs pooled": points}
    return pd.DataFrame({
        label: {s: str(st.bootstrap_correlation(g[s].to_numpy(), g[TEST].to_numpy(), rng,
                                                method))
                for s in sets}
        for label, g in groups.items()})


def set_comparisons(evals: pd.DataFrame, runs: Sequence[str], sets: Sequence[str],
                    rng: np.random.Generator) -> pd.DataFrame:
    """The paper's claims as paired tests over the pooled checkpoints: does the short set
    it selects by (22S, R1) rank the checkpoints closer to the test than the tiny, the long
    and the smaller short set? Spearman difference, bootstrap CI, one-sided p."""
    points = checkpoint_table(evals, runs, sets)
    others = [s for s in sets if s != SELECTION_SET and s.split(" ")[0] in PAPER_RIVALS]
    rows = {}
    for other in others:
        if SELECTION_SET not in points:
            break
        c = st.compare_correlations(points[SELECTION_SET].to_numpy(),
                                    points[other].to_numpy(), points[TEST].to_numpy(), rng)
        rows[f"{SELECTION_SET} vs {other}"] = {
            "Spearman difference [95% CI]": str(c.difference),
            "p (the first no better)": "n/a" if np.isnan(c.p_value) else f"{c.p_value:.3f}"}
    return pd.DataFrame(rows).T


def tab4(evals: pd.DataFrame, losses: pd.DataFrame, runs: Sequence[str],
         sets: Sequence[str]) -> pd.DataFrame:
    rows = {"naive (last epoch)": "last", "validation loss": "loss", **{s: s for s in sets}}
    table = {
        run: {label: test_ds(evals, run, selected_epoch(evals, losses, run, by))
              for label, by in rows.items()}
        for run in runs
    }
    frame = pd.DataFrame(table)
    expert = evals[(evals.run == EXPERT) & (evals.eval_set == TEST)].driving_score.mean()
    frame.loc["expert"] = expert
    return frame


def regret(evals: pd.DataFrame, table4: pd.DataFrame, runs: Sequence[str]) -> pd.DataFrame:
    """Tab. 4 as regret: the test DS of each run's best checkpoint minus that of the one a
    rule selects (0: the rule found the best), with the mean over runs."""
    best = {run: float(curve(evals, run, TEST).max()) for run in runs}
    frame = pd.DataFrame({run: best[run] - table4[run].drop("expert") for run in runs})
    frame["mean over runs"] = frame.mean(axis=1)
    return frame


def tab5(evals: pd.DataFrame, losses: pd.DataFrame, runs: Sequence[str]) -> pd.DataFrame:
    """DS, RC, IS and per-km rates, mean +- std over test runs of the selected checkpoints."""
    metrics = ["driving_score", "route_completion", "infraction_score",
               *sorted(c for c in evals.columns if c.startswith("per_km."))]
    table = {}
    for run in [*runs, EXPERT]:
        if run == EXPERT:
            rows = evals[(evals.run == EXPERT) & (evals.eval_set == TEST)]
        else:
            epoch = selected_epoch(evals, losses, run, SELECTION_SET)
            rows = evals[(evals.run == run) & (evals.eval_set == TEST) & (evals.epoch == epoch)]
        table[run] = {m: _mean_std(rows[m]) for m in metrics}
    return pd.DataFrame(table).T


def _mean_std(values: pd.Series) -> str:
    """'mean ± std' over test runs; n/a where nothing was measured (no km driven)."""
    values = values.dropna()
    if values.empty:
        return "n/a"
    return f"{values.mean():.1f} ± {values.std(ddof=0):.1f}"


def plot_curves(evals: pd.DataFrame, run: str, sets: Sequence[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    from networks.render import save_figure

    fig, ax = plt.subplots(figsize=(7, 4))
    for name in sets:
        c = curve(evals, run, name)
        ax.plot(c.index, c.values, marker="o", ms=3, label=name)
    c = curve(evals, run, TEST)
    ax.plot(c.index, c.values, color="black", lw=2.5, marker="s", label=TEST)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # epochs are whole numbers
    ax.set_xlabel("epoch")
    ax.set_ylabel("driving score DS [%]")
    ax.set_title(f"Fig. 4: DS per epoch, trained on {run}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    save_figure(fig, path, 120)


def plot_correlations(matrix: pd.DataFrame, run: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from networks.render import save_figure

    fig, ax = plt.subplots(figsize=(7, 6))
    values = matrix.to_numpy(dtype=float)
    image = ax.imshow(values, cmap="RdBu", vmin=-1, vmax=1)
    ax.set_xticks(range(len(matrix)), matrix.columns, rotation=45, ha="right", fontsize=8)
    ax.set_yticks(range(len(matrix)), matrix.index, fontsize=8)
    for i in range(len(matrix)):
        for j in range(len(matrix)):
            text = "n/a" if np.isnan(values[i, j]) else f"{values[i, j]:.2f}"
            dark = not np.isnan(values[i, j]) and abs(values[i, j]) > 0.6
            ax.text(j, i, text, ha="center", va="center", fontsize=7,
                    color="white" if dark else "black")
    ax.set_title(f"Fig. 5: Pearson (upper) / Spearman (lower), {run}")
    fig.colorbar(image, ax=ax, shrink=0.8)
    fig.tight_layout()
    save_figure(fig, path, 120)


def beyond_the_paper(t: StudyTables, runs: Sequence[str], middle: Sequence[str],
                     rng: np.random.Generator) -> list[str]:
    """Bootstrap CIs of test DS, paired tests between runs, seed-variance split."""
    lines = ["## Beyond the paper", "",
             "Test DS of each run's checkpoint selected on " + SELECTION_SET +
             ", with a 95% bootstrap interval over (route, simulation seed):", ""]
    per_route = {}
    for run in [*runs, EXPERT]:
        epoch = -1 if run == EXPERT else selected_epoch(t.evals, t.losses, run, SELECTION_SET)
        rows = t.routes[(t.routes.run == run) & (t.routes.eval_set == TEST) &
                        (t.routes.epoch == epoch)].sort_values(["sim_seed", "route_id"])
        per_route[run] = rows.driving_score.to_numpy()
        lines.append(f"- {run} (epoch {epoch}): DS {st.bootstrap_mean(per_route[run], rng)}")
    lines += ["", "Paired sign-flip test of \"A drives better than B\" over (route, seed) "
              "pairs, one-sided p-values:", "", "| A | B | mean DS difference | p |",
              "| --- | --- | ---: | ---: |"]
    names = [*runs, EXPERT]
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            if len(per_route[a]) == len(per_route[b]) and len(per_route[a]):
                diff = float(np.mean(per_route[a] - per_route[b]))
                first, second = (a, b) if diff >= 0 else (b, a)
                p = st.paired_sign_flip_test(per_route[first], per_route[second], rng)
                lines.append(f"| {first} | {second} | {abs(diff):.1f} | {p:.3f} |")
    if len(middle) >= 2:
        matrix = []
        for run in middle:
            epoch = selected_epoch(t.evals, t.losses, run, SELECTION_SET)
            rows = t.evals[(t.evals.run == run) & (t.evals.eval_set == TEST) &
                           (t.evals.epoch == epoch)].sort_values("sim_seed")
            matrix.append(rows.driving_score.to_numpy())
        width = min(len(r) for r in matrix)
        split = st.variance_split(np.array([r[:width] for r in matrix]))
        lines += ["", f"Variance of test DS for {', '.join(middle)} ({len(middle)} training "
                  f"seeds x {width} simulation seeds), which CARLA cannot separate: "
                  f"training seed {split.training_seed:.1f} DS², simulation seed "
                  f"{split.simulation_seed:.1f} DS² (std {np.sqrt(split.training_seed):.1f} "
                  f"and {np.sqrt(split.simulation_seed):.1f} DS)."]
    return lines


def _frontier_lines(designs: pd.DataFrame) -> list[str]:
    lines = ["## Validation signal per CPU-minute", "",
             "Each design draws its routes and seeds from those the study drove "
             f"({DRAWS} draws) and correlates the checkpoints' mean DS on them with their "
             "test DS (Spearman); `python -m pipeline study advise DIR --budget-cpu-min X` "
             "picks the best design within a budget.", ""]
    if designs.empty:
        return [*lines, "n/a: fewer than 3 checkpoints were driven on the test.", ""]
    shown = designs.assign(**{"spearman [90% of draws]": [
        f"{r.spearman:.2f} [{r.spearman_p05:.2f}, {r.spearman_p95:.2f}]"
        for r in designs.itertuples()]})[["kind", "routes", "seeds", "spearman [90% of draws]",
                                          "cpu_minutes"]]
    return [*lines, "![frontier](frontier.png)", "",
            _md(shown.set_index("kind").rename(columns={"cpu_minutes": "CPU-min"}), ".2f"), ""]


def _md(frame: pd.DataFrame, floatfmt: str = ".1f") -> str:
    shown = frame.map(lambda v: format(v, floatfmt) if isinstance(v, float) else str(v))
    shown = shown.replace("nan", "n/a")
    header = "| | " + " | ".join(str(c) for c in shown.columns) + " |"
    rule = "| --- |" + " ---: |" * len(shown.columns)
    body = ["| " + str(i) + " | " + " | ".join(row) + " |" for i, row in
            zip(shown.index, shown.to_numpy().tolist(), strict=True)]
    return "\n".join([header, rule, *body])


def write_report(t: StudyTables, out: Path, runs: Sequence[str], middle: Sequence[str],
                 val_sets: Sequence[str], seed: int, title: str,
                 preamble: Sequence[str] = ()) -> Path:
    """Write report.md with CSVs and PNGs beside it; returns the report's path.
    ``preamble``: lines printed under the title (how the study was run)."""
    rng = np.random.default_rng(seed)
    out.mkdir(parents=True, exist_ok=True)
    for name, frame in (("evals", t.evals), ("routes", t.routes), ("losses", t.losses),
                        ("cost", t.cost)):
        frame.to_csv(out / f"{name}.csv", index=False)
    figure_run = middle[0]
    plot_curves(t.evals, figure_run, val_sets, out / "fig4_ds_per_epoch.png")
    # Fig. 5 is over one run's epochs, as the paper's; with fewer than 3 validated epochs
    # every correlation would be undefined, so the checkpoints of all runs are pooled.
    pooled = len(curve(t.evals, figure_run, TEST)) < 3
    fig5_label = "all runs pooled" if pooled else figure_run
    corr = correlation_matrix(t.evals, t.losses, list(runs) if pooled else [figure_run],
                              val_sets)
    corr.to_csv(out / "fig5_correlations.csv")
    plot_correlations(corr, fig5_label, out / "fig5_correlations.png")
    table3 = tab3(t.evals, runs, val_sets, rng)
    table3.insert(0, "CPU-min / checkpoint",
                  [f"{t.cost.set_index('eval_set').cpu_minutes.get(s, float('nan')):.1f}"
                   for s in table3.index])
    table3s = tab3(t.evals, runs, val_sets, rng, "spearman")
    versus = set_comparisons(t.evals, runs, val_sets, rng)
    table4, table5 = tab4(t.evals, t.losses, runs, val_sets), tab5(t.evals, t.losses, runs)
    table4r = regret(t.evals, table4, runs)
    kinds = {str(k): str(v) for k, v in t.eval_sets["type"].items()} \
        if "type" in t.eval_sets else {}
    designs = frontier(t.routes, t.evals, kinds, rng)
    designs.to_csv(out / FRONTIER_FILE, index=False)
    if not designs.empty:
        plot_frontier(designs, out / "frontier.png", "Validation signal per CPU-minute")
    for name, frame in (("tab3", table3), ("tab3_spearman", table3s), ("tab3_tests", versus),
                        ("tab4", table4), ("tab4_regret", table4r), ("tab5", table5),
                        ("tab1", t.train_sets), ("tab2", t.eval_sets)):
        frame.to_csv(out / f"{name}.csv")
    lines = [
        f"# {title}", "", *preamble, *([""] if preamble else []),
        "## Tab. 1: training sets", "", _md(t.train_sets), "",
        "## Tab. 2: validation and test routes", "", _md(t.eval_sets), "",
        f"## Fig. 4: DS per epoch ({figure_run})", "", "![Fig. 4](fig4_ds_per_epoch.png)", "",
        f"## Fig. 5: correlations ({fig5_label})", "", "![Fig. 5](fig5_correlations.png)", "",
        "## Tab. 3: Pearson correlation of validation DS with test DS (95% bootstrap CI)", "",
        _md(table3), "",
        "Spearman rank correlation, the same checkpoints (95% bootstrap CI):", "",
        _md(table3s), "",
        "Does the short set rank the checkpoints better? Paired bootstrap over the pooled "
        "checkpoints of the Spearman difference (one-sided p that the first set is no "
        "better):", "", _md(versus) if not versus.empty else "n/a", "",
        "## Tab. 4: test DS of the checkpoint each criterion selects", "", _md(table4), "",
        "Regret: the test DS of the run's best checkpoint minus that of the selected one "
        "(0 is a perfect pick):", "", _md(table4r), "",
        f"## Tab. 5: test performance (checkpoint selected on {SELECTION_SET}), mean ± std "
        "over test runs", "", _md(table5.T), "",
        *beyond_the_paper(t, runs, middle, rng), "",
        *_frontier_lines(designs),
    ]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
