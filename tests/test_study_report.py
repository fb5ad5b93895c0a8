"""The study report from constructed result tables: selection logic and completeness."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from pipeline.study import report as sr

SETS = ["160T", "22S1 (R1)", "12L"]
RUNS = ["D100K-s0", "D160K-s0", "D160K-s1"]


def _tables() -> sr.StudyTables:
    rng = np.random.default_rng(0)
    evals, routes, losses = [], [], []
    for r, run in enumerate(RUNS):
        for epoch in (5, 10, 15):
            losses.append({"run": run, "epoch": epoch, "val_loss": 1.0 / epoch + 0.01 * r})
            for name in [*SETS, sr.TEST]:
                for sim_seed in (0, 1, 2) if name == sr.TEST else (0,):
                    # Test and 22S1 peak at epoch 10; 160T at 15; 12L flat-ish.
                    base = {5: 20.0, 10: 40.0, 15: 30.0}[epoch]
                    if name == "160T":
                        base = epoch * 4.0
                    ds = base + r + sim_seed
                    evals.append({"run": run, "train_set": run[:5], "train_seed": r, "epoch": epoch,
                                  "eval_set": name, "sim_seed": sim_seed, "driving_score": ds,
                                  "route_completion": 90.0, "infraction_score": ds / 0.9,
                                  "per_km.collisions_vehicle": 1.0})
                    for k in range(4):
                        route = str(k) if name == sr.TEST else f"{name.split(' ')[0]}::{k}"
                        routes.append({"run": run, "epoch": epoch, "eval_set": name,
                                       "sim_seed": sim_seed, "route_id": route,
                                       "driving_score": ds + rng.normal(), "cpu_s": 6.0 + k})
    for sim_seed in (0, 1, 2):
        evals.append({"run": "expert", "train_set": "expert", "train_seed": 0, "epoch": -1,
                      "eval_set": sr.TEST, "sim_seed": sim_seed, "driving_score": 70.0 + sim_seed,
                      "route_completion": 95.0, "infraction_score": 75.0,
                      "per_km.collisions_vehicle": 0.5})
        for k in range(4):
            routes.append({"run": "expert", "epoch": -1, "eval_set": sr.TEST, "sim_seed": sim_seed,
                           "route_id": str(k), "driving_score": 70.0 + sim_seed})
    props = pd.DataFrame({"images": [10, 20]}, index=["D100K", "D160K"])
    return sr.StudyTables(pd.DataFrame(evals), pd.DataFrame(routes), pd.DataFrame(losses),
                          pd.DataFrame({"eval_set": SETS, "cpu_minutes": [3.0, 2.0, 4.0]}),
                          props, pd.DataFrame({"routes": [160, 22, 12],
                                               "type": ["tiny", "short", "long"]},
                                              index=["160T", "22S1", "12L"]))


def test_selection_picks_the_best_validation_epoch_and_the_lowest_loss() -> None:
    t = _tables()
    assert sr.selected_epoch(t.evals, t.losses, "D100K-s0", "22S1 (R1)") == 10
    assert sr.selected_epoch(t.evals, t.losses, "D100K-s0", "160T") == 15
    assert sr.selected_epoch(t.evals, t.losses, "D100K-s0", "last") == 15
    assert sr.selected_epoch(t.evals, t.losses, "D100K-s0", "loss") == 15
    # Test DS at epoch 10, run 0: mean over sim seeds 0..2 of 40 + seed.
    assert sr.test_ds(t.evals, "D100K-s0", 10) == pytest.approx(41.0)


def test_correlation_matrix_has_pearson_above_and_spearman_below() -> None:
    t = _tables()
    m = sr.correlation_matrix(t.evals, t.losses, ["D100K-s0"], SETS)
    assert m.loc["22S1 (R1)", sr.TEST] == pytest.approx(1.0)  # same curve shape
    assert m.loc[sr.TEST, "22S1 (R1)"] == pytest.approx(1.0)
    assert m.loc["160T", "Loss"] == pytest.approx(-0.9608, abs=1e-3)  # 4*epoch vs 1/epoch, by hand


def test_report_is_complete(tmp_path) -> None:
    path = sr.write_report(_tables(), tmp_path, RUNS, ["D160K-s0", "D160K-s1"], SETS, 0, "Smoke")
    text = path.read_text()
    for heading in ("Tab. 1", "Tab. 2", "Fig. 4", "Fig. 5", "Tab. 3", "Spearman rank",
                    "Does the short set rank", "Tab. 4", "Regret", "Tab. 5",
                    "Beyond the paper", "Variance of test DS", "Validation signal per CPU"):
        assert heading in text
    for name in ("fig4_ds_per_epoch.png", "fig5_correlations.png", "tab3.csv", "tab4.csv",
                 "tab5.csv", "evals.csv", "tab3_spearman.csv", "tab3_tests.csv",
                 "tab4_regret.csv", "frontier.csv", "frontier.png"):
        assert (tmp_path / name).stat().st_size > 0
    tab4 = pd.read_csv(tmp_path / "tab4.csv", index_col=0)
    assert tab4.loc["expert", "D100K-s0"] == pytest.approx(71.0)
    assert tab4.loc["22S1 (R1)", "D100K-s0"] == pytest.approx(41.0)


def test_tab3_pools_the_checkpoints_of_all_runs() -> None:
    t = _tables()
    table = sr.tab3(t.evals, RUNS, SETS, np.random.default_rng(0))
    # 12L is the test curve minus 1 DS in every run: pooled, they correlate perfectly.
    assert table.loc["12L", "all runs pooled"].startswith("1.00 [")
    # 160T vs test within a run: (20, 40, 60) vs (21, 41, 31) -> 0.5, by hand.
    assert table.loc["160T", "D100K-s0"].startswith("0.50 [")


def test_correlation_matrix_pools_runs_one_point_per_checkpoint() -> None:
    t = _tables()
    m = sr.correlation_matrix(t.evals, t.losses, RUNS, SETS)
    # Pooling adds run r to both sides: cov 200/3 + 2/3 over var 800/3 + 2/3 and
    # 200/3 + 2/3, i.e. sqrt(202 / 802), by hand; one run alone gives 0.5.
    assert m.loc["160T", sr.TEST] == pytest.approx(np.sqrt(202 / 802))
    assert sr.correlation_matrix(t.evals, t.losses, ["D100K-s0"], SETS).loc[
        "160T", sr.TEST] == pytest.approx(0.5)


def test_study_config_names_unknown_keys_and_bad_values(tmp_path) -> None:
    from pipeline.errors import PipelineError
    from pipeline.study.run import load_study_config

    typo = tmp_path / "typo.yaml"
    typo.write_text("epoch: 5\n")  # the key is epochs
    with pytest.raises(PipelineError, match="unknown key.*epoch "):
        load_study_config("smoke", typo)
    nested = tmp_path / "nested.yaml"
    nested.write_text("test: {kind: tiny, count: 1, rnus: 3}\n")
    with pytest.raises(PipelineError, match="unknown key.*rnus in test"):
        load_study_config("smoke", nested)
    bad = tmp_path / "bad.yaml"
    bad.write_text("seed: abc\n")
    with pytest.raises(PipelineError, match="bad value"):
        load_study_config("smoke", bad)
    ok = tmp_path / "ok.yaml"
    ok.write_text("epochs: 4\nworkers: 1\n")
    assert load_study_config("smoke", ok).epochs == 4


def test_regret_is_the_best_test_ds_minus_the_selected_one() -> None:
    t = _tables()
    table4 = sr.tab4(t.evals, t.losses, RUNS, SETS)
    regret = sr.regret(t.evals, table4, RUNS)
    # run 0: best test DS 41 at epoch 10; the last epoch (15) has 31; 22S1 picks epoch 10
    assert regret.loc["naive (last epoch)", "D100K-s0"] == pytest.approx(10.0)
    assert regret.loc["22S1 (R1)", "D100K-s0"] == pytest.approx(0.0)
    assert regret.loc["160T", "mean over runs"] == pytest.approx(10.0)


def test_the_short_set_is_tested_against_its_rivals() -> None:
    t = _tables()
    versus = sr.set_comparisons(t.evals, RUNS, SETS, np.random.default_rng(0))
    assert list(versus.index) == ["22S1 (R1) vs 160T", "22S1 (R1) vs 12L"]
    # 22S1 follows the test's shape, 160T grows with the epoch: the short set wins
    assert versus.loc["22S1 (R1) vs 160T", "Spearman difference [95% CI]"].startswith("0.")
    assert float(versus.loc["22S1 (R1) vs 160T", "p (the first no better)"]) < 0.1


def test_frontier_and_advice_from_the_drives_of_a_study() -> None:
    from pipeline.study.frontier import advise, frontier

    t = _tables()
    kinds = dict(t.eval_sets["type"])
    table = frontier(t.routes, t.evals, kinds, np.random.default_rng(0), draws=50)
    assert set(table.kind) == {"tiny", "short", "long"}
    short = table[table.kind == "short"].set_index("routes")
    tiny = table[table.kind == "tiny"].set_index("routes")
    assert short.loc[4, "spearman"] > tiny.loc[4, "spearman"] + 0.3
    # cost: route k costs 6 + k CPU-seconds, all four 30 s
    assert short.loc[4, "cpu_minutes"] == pytest.approx(0.5)
    assert short.loc[1, "cpu_minutes"] == pytest.approx(7.5 / 60.0, abs=0.02)
    best = advise(table, 1.0)
    assert best is not None and best.spearman == table.spearman.max()
    assert advise(table, 0.05) is None  # the cheapest design costs 0.1 CPU-minutes


def test_study_advise_prints_the_best_design_within_the_budget(tmp_path) -> None:
    import subprocess
    import sys

    from tests.conftest import REPO

    sr.write_report(_tables(), tmp_path, RUNS, ["D160K-s0", "D160K-s1"], SETS, 0, "Smoke")

    def advise(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "pipeline", "study", "advise", *args],
                              capture_output=True, text=True, cwd=REPO, timeout=120)

    done = advise(str(tmp_path), "--budget-cpu-min", "1")
    assert done.returncode == 0, done.stderr
    assert "expected Spearman with the test" in done.stdout and "CPU-minutes" in done.stdout
    for args, message in (((str(tmp_path), "--budget-cpu-min", "0.01"), "the cheapest costs"),
                          ((str(tmp_path / "nowhere"), "--budget-cpu-min", "1"),
                           "has no frontier.csv"),
                          ((str(tmp_path),), "needs the study's folder and --budget-cpu-min")):
        done = advise(*args)
        assert done.returncode != 0 and message in done.stderr
        assert len(done.stderr.strip().splitlines()) == 1


def test_the_frontier_plot_says_so_when_no_design_has_a_spearman(tmp_path) -> None:
    """A partial report whose checkpoints all scored the same on the test: every Spearman
    is undefined, and the plot says why instead of failing on a log axis with no data."""
    from pipeline.study.frontier import FRONTIER_COLUMNS, plot_frontier

    table = pd.DataFrame([["tiny", 1, 1, np.nan, np.nan, np.nan, 0.1, 5],
                          ["tiny", 2, 1, np.nan, np.nan, np.nan, 0.2, 5]],
                         columns=list(FRONTIER_COLUMNS))
    plot_frontier(table, tmp_path / "frontier.png", "frontier")
    assert (tmp_path / "frontier.png").stat().st_size > 1000
