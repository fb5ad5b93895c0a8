"""The evaluation page: every evaluation folder gets an index.html that a real headless
browser renders, with its table sortable and its pictures loading."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from pipeline.evaluation.batch import evaluate_routes
from pipeline.rollout import RolloutConfig
from pipeline.routes.generate import generate_routes
from pipeline.routes.leaderboard import write_routes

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


def _video_stream(path: Path) -> str:
    import imageio_ffmpeg

    probe = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(path)],
                           capture_output=True, text=True)
    return next((line for line in probe.stderr.splitlines() if "Video:" in line), "")


@pytest.fixture(scope="module")
def videos(tmp_path_factory) -> Path:
    """An evaluation driven without videos, then asked for them (--video on a finished
    evaluation drives its runs again)."""
    tmp = tmp_path_factory.mktemp("videos")
    write_routes(tmp / "routes.xml", generate_routes("Town05", "tiny", 2, 4))
    config = RolloutConfig(vehicles=5, pedestrians=5, max_time_s=6.0)
    for video in (False, True):
        evaluate_routes("baseline:constant-throttle", tmp / "routes.xml", out=tmp / "eval",
                        rollout_config=config, progress=False, video=video)
    return tmp / "eval"


@pytest.mark.sumo
def test_videos_are_h264_and_a_finished_evaluation_gets_them_by_driving_again(
        videos: Path) -> None:
    clips = sorted((videos / "videos").glob("*.mp4"))
    assert [c.stem for c in clips] == [p.stem for p in sorted((videos / "records").glob("*"))]
    stream = _video_stream(clips[0])
    assert "h264" in stream and "yuv420p" in stream and "512x320" in stream
    assert not (videos / ".redrive").exists()


@pytest.mark.sumo
def test_a_run_that_drives_differently_again_keeps_its_video_apart(videos: Path,
                                                                   caplog) -> None:
    import json

    key = sorted((videos / "records").glob("*.json"))[0].stem
    record = videos / "records" / f"{key}.json"
    data = json.loads(record.read_text())
    data["ticks"] += 1  # as if the code had changed since the run was scored
    record.write_text(json.dumps(data))
    (videos / "videos" / f"{key}.mp4").unlink()
    routes = Path(json.loads((videos / "run.json").read_text())["routes"])
    with caplog.at_level("WARNING"):
        evaluate_routes("baseline:constant-throttle", routes, out=videos, progress=False,
                        video=True, rollout_config=RolloutConfig(vehicles=5, pedestrians=5,
                                                                 max_time_s=6.0))
    assert "differs from its record (ticks)" in caplog.text
    assert (videos / "videos" / f"{key}.redrive.mp4").is_file()
    assert not (videos / "videos" / f"{key}.mp4").exists()


@pytest.mark.sumo
@needs_browser
def test_the_browser_plays_the_videos(videos: Path) -> None:
    dom = _browser("--dump-dom", (videos / "index.html").as_uri()).stdout
    assert re.search(r"(\d+) of \1 videos playable", dom), re.findall(r'media-status">[^<]*', dom)
