"""The evaluation page: every evaluation folder gets an index.html that a real headless
browser renders, with its table sortable and its pictures loading."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from pipeline.evaluation.batch import evaluate_routes
from pipeline.routes.generate import generate_routes
from pipeline.routes.leaderboard import write_routes
from pipeline.rollout import RolloutConfig

CHROMIUM = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome")
                 if shutil.which(n)), None)
needs_browser = pytest.mark.skipif(CHROMIUM is None, reason="no Chromium (apt install chromium)")


@pytest.fixture(scope="module")
def evaluation(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("page")
    write_routes(tmp / "routes.xml", generate_routes("Town05", "tiny", 3, 4))
    out = tmp / "eval"
    evaluate_routes("baseline:constant-throttle", tmp / "routes.xml", out=out, seeds=(0, 1),
                    rollout_config=RolloutConfig(vehicles=5, pedestrians=5, max_time_s=8.0),
                    progress=False)
    return out


def _browser(*args: str, timeout: int = 120) -> subprocess.CompletedProcess:
    return subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu",
                           "--virtual-time-budget=8000", *args], capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.sumo
def test_every_evaluation_writes_a_page_that_links_its_files(evaluation: Path) -> None:
    page = (evaluation / "index.html").read_text()
    keys = [p.stem for p in sorted((evaluation / "records").glob("*.json"))]
    assert len(keys) == 6
    for key in keys:
        assert f'href="records/{key}.json"' in page and f'src="routes/{key}.png"' in page
    assert "/tmp" not in page.split("<h1>")[1].split("</p>")[1]  # links are relative


@pytest.mark.sumo
@needs_browser
def test_a_headless_browser_shows_the_table_and_loads_the_pictures(evaluation: Path,
                                                                   tmp_path: Path) -> None:
    url = (evaluation / "index.html").as_uri()
    shot = tmp_path / "page.png"
    done = _browser(f"--screenshot={shot}", "--window-size=1300,1600", url)
    assert shot.is_file() and shot.stat().st_size > 50_000, done.stderr[-2000:]
    dom = _browser("--dump-dom", url + "#sort=-DS").stdout
    assert "all 6 pictures loaded" in dom
    rows = re.findall(r'<tr id="row-[^"]+".*?</tr>', dom, re.S)
    assert len(rows) == 6
    ds = [float(re.findall(r'data-value="([^"]*)"', row)[3]) for row in rows]
    assert ds == sorted(ds, reverse=True)  # #sort=-DS: the best run first
    (evaluation / "routes" / sorted((evaluation / "routes").iterdir())[0].name).unlink()
    dom = _browser("--dump-dom", url).stdout
    assert "1 of 6 pictures did not load" in dom
