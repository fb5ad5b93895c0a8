"""The smoke-scale study end to end: every stage runs, the report is complete and its
numbers agree with the evaluation tables it was made from."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

pytestmark = pytest.mark.sumo

SECTIONS = ("Tab. 1", "Tab. 2", "Fig. 4", "Fig. 5", "Tab. 3", "Tab. 4", "Tab. 5",
            "Beyond the paper", "Paired sign-flip test", "Variance of test DS")


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("study") / "smoke"
    proc = subprocess.run([sys.executable, "-m", "pipeline", "study", "--scale", "smoke",
                           "--out", str(out)], capture_output=True, text=True, timeout=3000)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out


def test_report_has_every_table_and_figure(study: Path) -> None:
    text = (study / "report.md").read_text()
    for section in SECTIONS:
        assert section in text, section
    for name in ("fig4_ds_per_epoch.png", "fig5_correlations.png"):
        assert (study / name).stat().st_size > 10_000
    for name in ("tab1", "tab2", "tab3", "tab4", "tab5"):
        assert len(pd.read_csv(study / f"{name}.csv")) >= 1
    assert "stopped after 10 simulated seconds" in text  # the smoke scale's cap is stated
    departs = text.split("How this study departs from the paper:")[1].split("## ")[0]
    assert "2 epochs validated every 1 (the paper: 50 every 5)" in departs
    assert "1 tiny Town05 route(s) x 3 simulation seeds (the paper: 10 long x 3)" in departs


def test_report_numbers_agree_with_the_evaluations(study: Path) -> None:
    evals = pd.read_csv(study / "evals.csv")
    runs = ["D100K-s0", "D160K-s0", "D160K-s1", "D220K-s0"]
    assert sorted(set(evals.run) - {"expert"}) == sorted(runs)
    test = evals[evals.eval_set == "Test"]
    assert set(test.sim_seed) == {0, 1, 2}  # three test runs
    tab4 = pd.read_csv(study / "tab4.csv", index_col=0)
    expert = test[test.run == "expert"].driving_score.mean()
    assert tab4.loc["expert"].to_numpy() == pytest.approx(np.full(len(runs), expert))
    for run in runs:  # the naive row is the test DS of the last epoch
        last = test[(test.run == run) & (test.epoch == test[test.run == run].epoch.max())]
        assert tab4.loc["naive (last epoch)", run] == pytest.approx(last.driving_score.mean())
    assert ((evals.driving_score >= 0) & (evals.driving_score <= 100)).all()
    assert (evals.driving_score <= evals.route_completion + 1e-9).all()  # DS = RC * IS <= RC
    routes = pd.read_csv(study / "routes.csv")
    per_set = routes.groupby(["run", "epoch", "eval_set", "sim_seed"]).driving_score.mean()
    merged = evals.set_index(["run", "epoch", "eval_set", "sim_seed"]).driving_score
    assert per_set.to_numpy() == pytest.approx(merged.loc[per_set.index].to_numpy())


def test_train_sets_grow_in_the_papers_proportions(study: Path) -> None:
    tab1 = pd.read_csv(study / "tab1.csv", index_col=0)
    images = tab1["# images"]
    assert images["D100K"] <= images["D160K"] <= images["D220K"]


def test_a_running_study_writes_a_partial_report(study: Path, tmp_path: Path) -> None:
    """The report over what a study has so far: the expert and one run's checkpoints."""
    import shutil

    from pipeline.study.run import _report, load_study_config

    config = load_study_config("smoke")
    assert "Partial report" not in (study / "report.md").read_text()  # the final one
    evals = pd.read_csv(study / "evals.csv")
    routes = pd.read_csv(study / "routes.csv")
    first = evals[evals.run.isin(["expert", "D100K-s0"])]
    out = tmp_path / "partial"
    shutil.copytree(study / "routes", out / "routes")
    report = _report(config, out, {s.name: out / "routes" / f"{s.name}.xml"
                                   for s in [*config.val_sets, config.test]},
                     {name: study / "data" / name for name in [*config.train_sets, "val"]},
                     {run: study / "runs" / run for run, _, _ in config.runs},
                     first.to_dict("records"), routes[routes.run.isin(first.run)].to_dict(
                         "records"), {}, partial=(4, 13))
    text = report.read_text()
    assert "**Partial report**: 4 of 13 checkpoints" in text and "D100K-s0" in text
    assert "D220K-s0" not in text  # runs without a test result yet are left out
