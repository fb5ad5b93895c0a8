"""``python -m pipeline study``: the paper's experiments end to end at a chosen scale.

Stages, each resumable (finished outputs are kept and skipped):
1. routes: training routes in the training towns, the validation sets (Tab. 2) in the
   validation towns, the long test set in Town05;
2. data: one expert collection over interleaved training routes, cut into the three
   training sets in Tab. 1's proportions (nested prefixes, so the maneuver mix is equal);
3. training: each set, and the middle set under a second training seed;
4. validation and testing of every ``validate_every``-th checkpoint on every set
   (the test set under ``test.runs`` simulation seeds), and the expert on the test set;
5. the report (see :mod:`pipeline.study.report`).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
import yaml

from networks.errors import one_line
from networks.files import OutputLock, atomic_write_json, load_yaml, safe_file_stem
from pipeline.errors import PipelineError

log = logging.getLogger(__name__)
PRESETS = Path(__file__).with_name("presets")
KINDS = ("tiny", "short", "long")


@dataclass(frozen=True, slots=True)
class EvalSetSpec:
    name: str
    count: int
    kind: str = "short"
    subset_of: str | None = None
    sim_seeds: tuple[int, ...] = (0,)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"validation set {self.name}: unknown kind {self.kind!r}")
        if self.count < 1:
            raise ValueError(f"validation set {self.name}: count must be >= 1")


@dataclass(frozen=True, slots=True)
class StudyConfig:
    name: str
    train_towns: tuple[str, ...]
    val_towns: tuple[str, ...]
    test_town: str
    model: str
    epochs: int
    validate_every: int
    batch_size: int
    train_sets: Mapping[str, int]
    route_kinds: tuple[str, ...]
    routes_per_town: int
    middle: str
    middle_seeds: tuple[int, ...]
    val_sets: tuple[EvalSetSpec, ...]
    test: EvalSetSpec
    test_runs: int = 3
    vehicles: int | None = None
    pedestrians: int = 40
    workers: int = 2
    eval_batch: int = 8  # routes an evaluation worker drives side by side (checkpoints)
    seed: int = 0
    max_route_s: float | None = None  # cap on simulated seconds per validation route
    test_max_route_s: float | None = None  # cap on the test's routes (smoke only)
    shift_views: float = 0.0  # share of training frames seen from shifted views (recovery)
    standing_keep: float | None = None  # train --standing-keep (None: train's default)
    train_threads: int = 1  # torch threads per training run
    backend: str = "local"
    address: str | None = None
    teacher: str = "expert"  # the privileged agent that collects the data and is the expert row
    teacher_config: str | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for what, set_names in (("training set", list(self.train_sets)),
                            ("validation set", [v.name for v in self.val_sets])):
            for name in set_names:  # they name the study's files and folders
                if not isinstance(name, str) or not name or safe_file_stem(name) != name:
                    raise ValueError(f"{what} name {name!r} must be letters, digits, '_', '.' "
                                     f"or '-' (not starting with '.'): it names files")
        if not self.middle_seeds:
            raise ValueError("middle_seeds must name at least one training seed")
        if self.middle not in self.train_sets:
            raise ValueError(f"middle set {self.middle!r} is not one of {list(self.train_sets)}")
        if self.epochs < 1 or not 1 <= self.validate_every <= self.epochs:
            raise ValueError("need epochs >= 1 and 1 <= validate_every <= epochs")
        if self.workers < 1 or self.eval_batch < 1:
            raise ValueError(f"workers and eval_batch must be >= 1, got {self.workers} and "
                             f"{self.eval_batch}")
        names = {s.name for s in self.val_sets}
        for s in self.val_sets:
            if s.subset_of is not None and s.subset_of not in names:
                raise ValueError(f"validation set {s.name}: subset_of {s.subset_of!r} unknown")
            parent = next((p for p in self.val_sets if p.name == s.subset_of), None)
            if parent is not None and not set(s.sim_seeds) <= set(parent.sim_seeds):
                raise ValueError(f"validation set {s.name}: its seeds must be its parent's")

    @property
    def runs(self) -> list[tuple[str, str, int]]:
        """(run name, training set, training seed) for every training run."""
        out = []
        for name in self.train_sets:
            for seed in self.middle_seeds if name == self.middle else self.middle_seeds[:1]:
                out.append((f"{name}-s{seed}", name, seed))
        return out

    @property
    def validated_epochs(self) -> list[int]:
        return list(range(self.validate_every, self.epochs + 1, self.validate_every))


def load_study_config(scale: str, override: Path | None = None) -> StudyConfig:
    """A scale preset (smoke|cpu|paper), optionally merged with a user YAML."""
    path = PRESETS / f"{scale}.yaml"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in PRESETS.glob("*.yaml")))
        raise PipelineError(f"unknown study scale {scale!r} (known: {known})")
    raw = load_yaml(path)
    if override is not None:
        try:
            user = load_yaml(Path(override)) or {}
        except (OSError, ValueError) as exc:
            raise PipelineError(f"cannot read study config {override}: {one_line(exc)}"
                                ) from None
        if not isinstance(user, dict):
            raise PipelineError(f"study config {override} is not a mapping of keys to values")
        unknown = sorted(set(user) - set(raw) - OPTIONAL_KEYS)
        if unknown:  # a typo would otherwise be dropped without a word
            raise PipelineError(f"study config {override}: unknown key(s) {', '.join(unknown)} "
                                f"(known: {', '.join(sorted(set(raw) | OPTIONAL_KEYS))})")
        _check_nested_keys(user, override)
        raw.update(user)
    return _from_raw(raw)


# Keys a study config may set that a scale preset need not hold, with their defaults: the
# StudyConfig fields with a default, but those set elsewhere (the CLI's backend and
# address, the test set's runs) and the free-form extra.
DEFAULTS = {f.name: f.default for f in dataclasses.fields(StudyConfig)
            if f.default is not dataclasses.MISSING
            and f.name not in ("backend", "address", "test_runs")}
OPTIONAL_KEYS = frozenset(DEFAULTS)
SET_KEYS = frozenset({"kind", "count", "subset_of", "sim_seeds"})  # of a val_sets entry
TEST_KEYS = frozenset({"kind", "count", "runs"})


def _check_nested_keys(user: Mapping[str, Any], where: Path) -> None:
    """Unknown keys inside the validation sets and the test set (a typo would be dropped)."""
    sets = user.get("val_sets")
    entries = [(f"val_sets.{name}", v, SET_KEYS) for name, v in
               (sets.items() if isinstance(sets, Mapping) else ()) if isinstance(v, Mapping)]
    if isinstance(user.get("test"), Mapping):
        entries.append(("test", user["test"], TEST_KEYS))
    for name, entry, known in entries:
        unknown = sorted(set(entry) - known)
        if unknown:
            raise PipelineError(f"study config {where}: unknown key(s) {', '.join(unknown)} in "
                                f"{name} (known: {', '.join(sorted(known))})")


def _from_raw(raw: dict[str, Any]) -> StudyConfig:
    try:
        sets = raw["val_sets"]
        val = tuple(
            EvalSetSpec(name=name, count=int(v["count"]),
                        kind=v.get("kind", sets.get(v.get("subset_of"), {}).get("kind", "short")),
                        subset_of=v.get("subset_of"),
                        sim_seeds=tuple(int(seed) for seed in v.get("sim_seeds", (0,))))
            for name, v in sets.items()
        )
        test = raw["test"]
        return StudyConfig(
            name=str(raw["name"]), train_towns=_names(raw, "train_towns"),
            val_towns=_names(raw, "val_towns"), test_town=_name(raw, "test_town"),
            model=_name(raw, "model"),
            epochs=int(raw["epochs"]), validate_every=int(raw["validate_every"]),
            batch_size=int(raw["batch_size"]),
            train_sets={k: int(v) for k, v in raw["train_sets"].items()},
            route_kinds=_names(raw, "route_kinds"), routes_per_town=int(raw["routes_per_town"]),
            middle=raw["middle"], middle_seeds=tuple(int(v) for v in raw["middle_seeds"]),
            val_sets=val,
            test=EvalSetSpec("Test", int(test["count"]), test.get("kind", "long")),
            test_runs=int(test.get("runs", 3)),
            vehicles=_optional_number(raw, "vehicles", int),
            pedestrians=int(raw.get("pedestrians", DEFAULTS["pedestrians"])),
            workers=int(raw.get("workers", DEFAULTS["workers"])),
            eval_batch=int(raw.get("eval_batch", DEFAULTS["eval_batch"])),
            seed=int(raw.get("seed", DEFAULTS["seed"])),
            max_route_s=_optional_number(raw, "max_route_s", float),
            test_max_route_s=_optional_number(raw, "test_max_route_s", float),
            shift_views=float(raw.get("shift_views", DEFAULTS["shift_views"])),
            standing_keep=_optional_number(raw, "standing_keep", float),
            train_threads=int(raw.get("train_threads", DEFAULTS["train_threads"])),
            teacher=str(raw.get("teacher", DEFAULTS["teacher"])),
            teacher_config=raw.get("teacher_config", DEFAULTS["teacher_config"]),
        )
    except (KeyError, TypeError) as exc:
        raise PipelineError(f"study config is missing or mistypes {exc}") from None
    except AttributeError as exc:  # a section that should be a mapping is not one
        raise PipelineError(f"study config has a section of the wrong shape: {exc}") from None
    except ValueError as exc:
        raise PipelineError(f"study config has a bad value: {exc}") from None


def _optional_number(raw: Mapping[str, Any], key: str, kind: type) -> Any:
    """raw[key] (its default when absent or null) as a finite ``kind``; TypeError naming
    the key otherwise."""
    value = raw.get(key, DEFAULTS[key])
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise TypeError(f"{key!r}: {value!r} is not a number")
    return kind(value)


MAX_NAMES = 64  # towns or route kinds one key of a study config may list


def _name(raw: Mapping[str, Any], key: str) -> str:
    value = raw[key]
    if not isinstance(value, str) or not value:
        raise PipelineError(f"study config: {key} must be a name, got {type(value).__name__}")
    return value


def _names(raw: Mapping[str, Any], key: str) -> tuple[str, ...]:
    """A list of names (towns, route kinds): every item a non-empty string, at most
    MAX_NAMES of them."""
    value = raw[key]
    if (not isinstance(value, list | tuple) or not 0 < len(value) <= MAX_NAMES
            or not all(isinstance(v, str) and v for v in value)):
        raise PipelineError(f"study config: {key} must list 1 to {MAX_NAMES} names")
    return tuple(value)


def eval_set_names(config: StudyConfig) -> list[str]:
    """Report names: a set under several simulation seeds appears once per seed (R1, R2)."""
    names = []
    for s in config.val_sets:
        if len(s.sim_seeds) > 1:
            names += [f"{s.name} (R{i + 1})" for i in range(len(s.sim_seeds))]
        else:
            names.append(s.name)
    return names


Progress = Callable[[str], None]


def make_route_sets(config: StudyConfig, out: Path) -> dict[str, Path]:
    """Validation sets and the test set as route files under ``out/routes``."""
    from pipeline.data.collect import interleave
    from pipeline.routes.generate import generate_routes
    from pipeline.routes.leaderboard import load_routes, write_routes

    root = out / "routes"
    root.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    specs_by_name: dict[str, list[Any]] = {}
    ordered = sorted(config.val_sets, key=lambda s: s.subset_of is not None)
    for draw, s in enumerate([*ordered, config.test]):
        path = root / f"{s.name}.xml"
        if path.is_file():
            specs = load_routes(path)
        elif s.subset_of is not None:
            specs = specs_by_name[s.subset_of][: s.count]
        else:
            towns = (config.test_town,) if s is config.test else config.val_towns
            per_town = -(-s.count // len(towns))
            seed = config.seed + 1000 + 97 * draw
            specs = interleave([generate_routes(t, s.kind, per_town, seed + i)
                                for i, t in enumerate(towns)])[: s.count]
            if not specs:
                raise PipelineError(f"no {s.kind} routes could be generated for set {s.name}")
        if not path.is_file():
            write_routes(path, specs)
        specs_by_name[s.name], paths[s.name] = specs, path
    return paths


def make_datasets(config: StudyConfig, out: Path, progress: Progress) -> dict[str, Path]:
    """One interleaved expert collection, cut into the training sets by frame count, plus
    an offline-validation dataset driven on the first validation set's short routes."""
    from pipeline.data.collect import CollectConfig, collect
    from pipeline.rollout import RolloutConfig

    rollout = RolloutConfig(vehicles=config.vehicles, pedestrians=config.pedestrians)
    pool = out / "data" / "pool"
    progress(f"collecting training data in {', '.join(config.train_towns)}")
    collect(CollectConfig(
        towns=config.train_towns, kinds=config.route_kinds, count=config.routes_per_town,
        seed=config.seed, workers=config.workers, image_px=_preset_px(config)[0],
        bev_px=_preset_px(config)[1], target_frames=max(config.train_sets.values()),
        rollout=rollout, backend=config.backend, address=config.address,
        shift_views=config.shift_views, agent=config.teacher,
        agent_config=config.teacher_config), pool, resume=True)
    sets = {name: cut_dataset(pool, out / "data" / name, frames)
            for name, frames in config.train_sets.items()}
    short = next((s for s in config.val_sets if s.kind == "short" and s.subset_of is None),
                 config.val_sets[0])
    progress("collecting the offline validation data")
    collect(CollectConfig(  # the routes file names each route's town (the val towns)
        towns=(), routes_file=str(out / "routes" / f"{short.name}.xml"),
        seed=config.seed + 1, workers=config.workers, image_px=_preset_px(config)[0],
        bev_px=_preset_px(config)[1], rollout=rollout, backend=config.backend,
        address=config.address, agent=config.teacher, agent_config=config.teacher_config),
        out / "data" / "val", resume=True)
    sets["val"] = out / "data" / "val"
    return sets


def departures(config: StudyConfig) -> list[str]:
    """Report lines naming each way this study's setup departs from the paper's (the
    'paper' preset: its Tab. 1 and 2, 50 epochs validated every 5, the paper model)."""
    paper = load_study_config("paper")
    if config.name == paper.name:
        return []
    rows = []
    sizes = ", ".join(f"{k} {v}" for k, v in config.train_sets.items())
    paper_sizes = ", ".join(f"{k} {v}" for k, v in paper.train_sets.items())
    if dict(config.train_sets) != dict(paper.train_sets):
        rows.append(f"training frames {sizes} (the paper: {paper_sizes}; the same "
                    "proportions)")
    if (config.epochs, config.validate_every) != (paper.epochs, paper.validate_every):
        rows.append(f"{config.epochs} epochs validated every {config.validate_every} (the "
                    f"paper: {paper.epochs} every {paper.validate_every})")
    if config.model != paper.model:
        camera, bev = _preset_px(config)
        rows.append(f"the `{config.model}` TransFuser, camera {camera} px and LiDAR BEV "
                    f"{bev} px (the paper: the `{paper.model}` model)")
    if config.shift_views > 0.0 or config.standing_keep is not None:
        keep = "train's default" if config.standing_keep is None else f"{config.standing_keep:g}"
        rows.append(f"a recipe the paper does not use (results/learned-agent): recovery "
                    f"views in {config.shift_views:.0%} of the training frames, frames where "
                    f"the expert stands kept at {keep}")
    sets = ", ".join(f"{s.name} {s.count}" for s in config.val_sets)
    rows.append(f"validation routes {sets} (the paper: "
                f"{', '.join(f'{s.name} {s.count}' for s in paper.val_sets)}); each set "
                "keeps its name, its route kind and its seeds")
    test, paper_test = config.test, paper.test
    if (test.count, test.kind, config.test_runs) != (paper_test.count, paper_test.kind,
                                                     paper.test_runs):
        rows.append(f"the test: {test.count} {test.kind} {config.test_town} route(s) x "
                    f"{config.test_runs} simulation seeds (the paper: {paper_test.count} "
                    f"{paper_test.kind} x {paper.test_runs})")
    if config.max_route_s is not None:
        rows.append(f"validation routes scored on their first {config.max_route_s:g} "
                    "simulated seconds (the paper drives them whole)")
    if config.vehicles is not None or config.pedestrians != paper.pedestrians:
        rows.append(f"{config.vehicles if config.vehicles is not None else 'per-town'} "
                    f"background vehicles and {config.pedestrians} walkers per route (the "
                    "paper: the Leaderboard's densities)")
    return ["", "How this study departs from the paper:", "", *(f"- {r}" for r in rows)]


def _preset_px(config: StudyConfig) -> tuple[int, int]:
    from model.config import load_preset

    preset = load_preset(config.model)
    return preset.sensors.camera_px, preset.sensors.bev_px


def cut_dataset(pool: Path, dest: Path, frames: int) -> Path:
    """A dataset of the pool's shortest shard prefix holding >= ``frames`` frames; shards
    are hard links (no copies), the manifest is the pool's, cut."""
    from sensors import shards

    manifest = shards.read_manifest(pool)
    kept, total = [], 0
    for shard in manifest["shards"]:
        if total >= frames:
            break
        kept.append(shard)
        total += shard["frames"]
    (dest / "shards").mkdir(parents=True, exist_ok=True)
    for shard in kept:
        link = dest / "shards" / shard["file"]
        if not link.exists():
            os.link(pool / "shards" / shard["file"], link)
    atomic_write_json(dest / "manifest.json", {**manifest, "shards": kept,
                                                       "cut_from": str(pool)})
    return dest


def train_runs(config: StudyConfig, data: Mapping[str, Path], out: Path,
               progress: Progress) -> dict[str, Path]:
    """Train every run through the ``train`` command (resuming a partial run)."""
    from pipeline.cli import main as pipeline_main

    runs = {}
    for run, train_set, seed in config.runs:
        run_dir = out / "runs" / run
        progress(f"training {run} on {train_set}")
        argv = ["train", "--data", str(data[train_set]), "--val-data", str(data["val"]),
                "--config", config.model, "--epochs", str(config.epochs),
                "--batch-size", str(config.batch_size), "--seed", str(seed),
                "--threads", str(config.train_threads), "--out", str(run_dir)]
        if config.standing_keep is not None:
            argv += ["--standing-keep", str(config.standing_keep)]
        if (run_dir / "metrics.csv").is_file():
            argv.append("--resume")
        if pipeline_main(argv) != 0:
            raise PipelineError(f"training {run} failed (see above)")
        runs[run] = run_dir
    return runs


@dataclass(frozen=True, slots=True)
class EvalBatch:
    """One evaluate call: routes of several sets in one file (ids "SET::id"), one seed set."""

    name: str
    sets: tuple[str, ...]
    seeds: tuple[int, ...]


TEST_SET = "Test"


def eval_batches(config: StudyConfig) -> list[EvalBatch]:
    """Group the (set, simulation seed) pairs into as few evaluate calls as possible.
    Subset sets (80T of 160T, ...) are not driven again: their routes are their parent's
    first routes, and the same (route, seed) gives the same record."""
    by_seed: dict[int, list[str]] = {}
    for s in config.val_sets:
        if s.subset_of is None:
            for seed in s.sim_seeds:
                by_seed.setdefault(seed, []).append(s.name)
    batches = [EvalBatch(f"val_seed{seed}", tuple(names), (seed,))
               for seed, names in sorted(by_seed.items())]
    return [*batches, EvalBatch("test", (TEST_SET,), tuple(range(config.test_runs)))]


def combined_routes(routes: Mapping[str, Path], batch: EvalBatch, out: Path) -> Path:
    """The batch's routes in one file, ids prefixed with their set's name."""
    from pipeline.routes.leaderboard import load_routes, write_routes

    path = out / "routes" / f"batch_{batch.name}.xml"
    if not path.is_file():
        specs = [dataclasses.replace(spec, route_id=f"{name}::{spec.route_id}")
                 for name in batch.sets for spec in load_routes(routes[name])]
        write_routes(path, specs)
    return path


def evaluate_all(config: StudyConfig, routes: Mapping[str, Path], runs: Mapping[str, Path],
                 out: Path, progress: Progress, partial: Callable[..., None] | None = None
                 ) -> tuple[list[dict], list[dict], dict[str, float]]:
    """Every validated checkpoint of every run on every set, and the expert on the test
    set (first, so that a partial report has its row); returns (eval rows, per-route rows,
    CPU-minutes per checkpoint per set). ``partial(evals, per_route, cost, done, total)``
    hears after each checkpoint."""
    from model.select import CHECKPOINT_DIR

    agents = [(run, train_set, seed, epoch,
               str(runs[run] / CHECKPOINT_DIR / f"epoch_{epoch:03d}.pt"))
              for run, train_set, seed in config.runs for epoch in config.validated_epochs]
    agents.insert(0, ("expert", "expert", 0, -1, config.teacher))  # the teacher's row
    routes = {**routes, TEST_SET: routes[config.test.name]}
    evals: list[dict] = []
    per_route: list[dict] = []
    cost: dict[str, list[float]] = {}
    for k, (run, train_set, train_seed, epoch, agent) in enumerate(agents, 1):
        for batch in eval_batches(config):
            if run == "expert" and batch.name != "test":
                continue
            who = "the expert" if run == "expert" else f"{run}, epoch {epoch}"
            seeds = ", ".join(str(s) for s in batch.seeds)
            progress(f"checkpoint {k} of {len(agents)}: {who} on {', '.join(batch.sets)} "
                     f"(simulation seed{'s' if len(batch.seeds) > 1 else ''} {seeds})")
            where = out / "evals" / run / f"epoch{epoch:03d}" / batch.name
            cap = config.test_max_route_s if batch.name == "test" else config.max_route_s
            _evaluate(agent, combined_routes(routes, batch, out), where, batch.seeds, config,
                      config.teacher_config if run == "expert" else None, cap)
            records = _records(where)
            for name, spec, sim_seed in _set_seeds(config, batch):
                parent = TEST_SET if spec is config.test else (spec.subset_of or spec.name)
                rows = [r for r in records if r["seed"] == sim_seed
                        and r["route_id"].split("::", 1)[0] == parent][: spec.count]
                evals.append({"run": run, "train_set": train_set, "train_seed": train_seed,
                              "epoch": epoch, "eval_set": name, "sim_seed": sim_seed,
                              **_scores(rows)})
                per_route += [{"run": run, "epoch": epoch, "eval_set": name,
                               "sim_seed": sim_seed, "route_id": r["route_id"],
                               "driving_score": _route_ds(r), "cpu_s": r.get("wall_s", 0.0)}
                              for r in rows]
                if run != "expert" and name != TEST_SET:
                    cost.setdefault(name, []).append(sum(r["wall_s"] for r in rows) / 60.0)
        # evals.csv grows as the study goes: a killed or running study shows what it has
        pd.DataFrame(evals).to_csv(out / "evals.csv", index=False)
        pd.DataFrame(per_route).to_csv(out / "routes.csv", index=False)
        if partial is not None and k < len(agents) and k % max(1, len(agents) // 4) == 0:
            partial(evals, per_route, {n: sum(v) / len(v) for n, v in cost.items()}, k,
                    len(agents))  # about four partial reports in a study
    return evals, per_route, {k: sum(v) / len(v) for k, v in cost.items()}


def _set_seeds(config: StudyConfig, batch: EvalBatch) -> list[tuple[str, EvalSetSpec, int]]:
    """(report name, set, simulation seed) of every result a batch yields, subsets included."""
    if batch.name == "test":
        return [(TEST_SET, config.test, seed) for seed in batch.seeds]
    out = []
    for s in config.val_sets:
        parent = next(p for p in config.val_sets if p.name == (s.subset_of or s.name))
        if parent.name not in batch.sets:
            continue
        for seed in batch.seeds:
            if seed in s.sim_seeds:
                out.append((_seeded_names(s)[s.sim_seeds.index(seed)], s, seed))
    return out


def _records(where: Path) -> list[dict[str, Any]]:
    """The evaluation's records, in route order; a failed run is among them and scores DS 0
    (pipeline.evaluation.scoring), as every run counts on the Leaderboard."""
    return [json.loads(p.read_text()) for p in sorted((where / "records").glob("*.json"))]


def _route_ds(record: Mapping[str, Any]) -> float:
    from pipeline.evaluation.files import record_tally
    from pipeline.evaluation.scoring import score_route

    return score_route(record_tally(record)).driving_score


def _evaluate(agent: str, routes: Path, where: Path, sim_seeds: tuple[int, ...],
              config: StudyConfig, agent_config: str | None = None,
              max_route_s: float | None = None) -> dict[str, Any]:
    from pipeline.evaluation.batch import evaluate_routes
    from pipeline.rollout import RolloutConfig

    rollout = RolloutConfig(vehicles=config.vehicles, pedestrians=config.pedestrians,
                            max_time_s=max_route_s)
    return evaluate_routes(agent, routes, out=where, seeds=sim_seeds, agent_config=agent_config,
                           workers=config.workers,  # a bar per evaluation, on stderr
                           batch=config.eval_batch, rollout_config=rollout, progress=True,
                           backend=config.backend, address=config.address)


def _scores(records: list[dict[str, Any]]) -> dict[str, float]:
    """DS, RC, IS [%] and per-km rates of one set under one simulation seed."""
    from pipeline.evaluation.files import record_tally
    from pipeline.evaluation.scoring import summarize

    if not records:
        nan = float("nan")
        return {"driving_score": nan, "route_completion": nan, "infraction_score": nan}
    figures = summarize([record_tally(r) for r in records])
    row = {k: figures[k] for k in ("driving_score", "route_completion", "infraction_score")}
    row |= {f"per_km.{k.removesuffix('_per_km')}": v for k, v in figures.items()
            if k.endswith("_per_km")}
    return row


def _seeded_names(spec: EvalSetSpec) -> list[str]:
    if len(spec.sim_seeds) > 1:
        return [f"{spec.name} (R{i + 1})" for i in range(len(spec.sim_seeds))]
    return [spec.name]


def run_study(config: StudyConfig, out: Path, progress: Progress = log.info) -> Path:
    """Run (or resume) the whole study into ``out``; returns the report's path. One study
    at a time holds ``out`` (networks.files.OutputLock)."""
    with OutputLock(out, "study"):
        return _run_study(config, out, progress)


def _run_study(config: StudyConfig, out: Path, progress: Progress) -> Path:
    from pipeline.backends import cluster

    (out / "study.yaml").write_text(yaml.safe_dump(_to_raw(config), sort_keys=False))
    with cluster(config.backend, config.address, config.workers):
        routes = make_route_sets(config, out)
        data = make_datasets(config, out, progress)
        runs = train_runs(config, data, out, progress)

        def partial(evals: list[dict], per_route: list[dict], cost: dict[str, float],
                    done: int, total: int) -> None:
            _report(config, out, routes, data, runs, evals, per_route, cost,
                    partial=(done, total))

        evals, per_route, cost = evaluate_all(config, routes, runs, out, progress, partial)
    return _report(config, out, routes, data, runs, evals, per_route, cost)


def _report(config: StudyConfig, out: Path, routes: Mapping[str, Path],
            data: Mapping[str, Path], runs: Mapping[str, Path], evals: list[dict],
            per_route: list[dict], cost: Mapping[str, float],
            partial: tuple[int, int] | None = None) -> Path:
    """Write the report; ``partial`` (done, total checkpoints): one over the runs with a
    test result so far, headed as partial (skipped while no run has one)."""
    from pipeline.study.report import TEST, StudyTables, write_report

    frame = pd.DataFrame(evals)
    runs_in_order = [run for run, _, _ in config.runs]
    middle = [run for run, name, _ in config.runs if name == config.middle]
    if partial is not None:
        tested = set(frame[frame.eval_set == TEST].run) if len(frame) else set()
        runs_in_order = [r for r in runs_in_order if r in tested]
        middle = [r for r in middle if r in tested] or runs_in_order[:1]
        if not runs_in_order or "expert" not in tested:
            return out / "report.md"
    losses = pd.concat([_losses(run, runs[run]) for run in runs_in_order], ignore_index=True)
    tables = StudyTables(
        evals=frame, routes=pd.DataFrame(per_route), losses=losses,
        cost=pd.DataFrame({"eval_set": list(cost), "cpu_minutes": list(cost.values())}),
        train_sets=_train_set_table(data, config), eval_sets=_eval_set_table(routes, config),
    )
    preamble = [] if partial is None else [
        f"**Partial report**: {partial[0]} of {partial[1]} checkpoints evaluated so far "
        f"(runs {', '.join(runs_in_order)}); the study is still running."]
    preamble += [] if config.max_route_s is None else [
        f"Validation routes stopped after {config.max_route_s:g} simulated seconds "
        "(`max_route_s`): longer ones are scored on their first part."]
    preamble += [] if config.test_max_route_s is None else [
        f"Test routes stopped after {config.test_max_route_s:g} simulated seconds "
        "(`test_max_route_s`), the expert's included: the test is not the whole route."]
    if config.test_max_route_s is None:
        preamble += ["The test routes ran to their end or to the Leaderboard's timeout."]
    preamble += departures(config)
    return write_report(tables, out, runs_in_order, middle, eval_set_names(config),
                        config.seed, f"sumodrive study, scale '{config.name}'", preamble)


def _to_raw(config: StudyConfig) -> dict[str, Any]:
    return json.loads(json.dumps({
        "name": config.name, "train_towns": config.train_towns, "val_towns": config.val_towns,
        "test_town": config.test_town, "model": config.model, "epochs": config.epochs,
        "validate_every": config.validate_every, "batch_size": config.batch_size,
        "train_sets": dict(config.train_sets), "route_kinds": config.route_kinds,
        "routes_per_town": config.routes_per_town, "middle": config.middle,
        "middle_seeds": config.middle_seeds,
        "val_sets": {s.name: {"kind": s.kind, "count": s.count, "subset_of": s.subset_of,
                              "sim_seeds": s.sim_seeds} for s in config.val_sets},
        "test": {"kind": config.test.kind, "count": config.test.count, "runs": config.test_runs},
        "vehicles": config.vehicles, "pedestrians": config.pedestrians,
        "workers": config.workers, "seed": config.seed, "max_route_s": config.max_route_s,
        "test_max_route_s": config.test_max_route_s, "shift_views": config.shift_views,
        "standing_keep": config.standing_keep, "train_threads": config.train_threads,
        "teacher": config.teacher, "teacher_config": config.teacher_config,
    }))


def _losses(run: str, run_dir: Path) -> pd.DataFrame:
    metrics = pd.read_csv(run_dir / "metrics.csv")
    return pd.DataFrame({"run": run, "epoch": metrics.epoch, "val_loss": metrics.val_loss})


def _train_set_table(data: Mapping[str, Path], config: StudyConfig) -> pd.DataFrame:
    from pipeline.data.stats import dataset_stats

    rows = {}
    for name in config.train_sets:
        s = dataset_stats(data[name])
        rows[name] = {"# images": s["images"], "# routes": s["routes"],
                      **{k: round(v, 1) for k, v in s["shares_pct"].items()}}
    return pd.DataFrame(rows).T.astype({"# images": int, "# routes": int})


def _eval_set_table(routes: Mapping[str, Path], config: StudyConfig) -> pd.DataFrame:
    from pipeline.routes.report import plan_file, route_stats

    rows = {}
    for s in [*config.val_sets, config.test]:
        stats = route_stats(plan_file(routes[s.name])[0])
        rows[s.name] = {"# routes": stats.count, "type": s.kind,
                        "mean length [m]": round(float(stats.lengths_m.mean()), 1),
                        **{k: round(v, 1) for k, v in stats.shares_pct.items()}}
    return pd.DataFrame(rows).T.astype({"# routes": int})
