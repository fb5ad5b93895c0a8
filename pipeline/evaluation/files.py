"""Files of an evaluation: atomic JSON records, the summary (JSON and CSV) built from them
with :mod:`pipeline.evaluation.scoring`, and the per-route table."""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from networks.files import atomic_write_text
from pipeline.errors import PipelineError
from pipeline.evaluation.criteria import InfractionKind
from pipeline.evaluation.scoring import (
    PER_KM_DEFINITION,
    RATE_COLUMNS,
    SCORE_NAMES,
    RouteTally,
    format_table,
    score_route,
    summarize_seeds,
)

SUMMARY_FORMAT = "sumodrive-eval-summary/1"


def _plain(value: Any) -> Any:
    """JSON-safe copy: NaN and infinities become null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON via a temporary file and os.replace, so readers never see half a file."""
    atomic_write_text(path, json.dumps(_plain(data), indent=1, sort_keys=True))


RECORD_KEYS = ("key", "route_id", "seed", "status")  # every record
KIND_NAMES = frozenset(kind.value for kind in InfractionKind)
DRIVE_KEYS = ("length_m", "progress_pct", "events")  # and every record of a drive


def has_drive(record: Mapping[str, Any]) -> bool:
    """Whether a record holds a drive: every "ok" run, and a run whose agent crashed
    mid-drive or in its ``destroy`` after the drive (status failed_agent, scored on what it
    drove)."""
    return all(key in record for key in DRIVE_KEYS)


def record_problem(record: Any) -> str | None:
    """Why a parsed record cannot be scored, or None when it can."""
    if not isinstance(record, dict):
        return "not a JSON object"
    needed = RECORD_KEYS + (DRIVE_KEYS if record.get("status") == "ok" else ())
    missing = [k for k in needed if k not in record]
    if missing:
        return f"lacks {', '.join(missing)}"
    if not isinstance(record["seed"], int) or isinstance(record["seed"], bool):
        return f"has seed {record['seed']!r}"
    if not has_drive(record):
        return None
    for key in ("length_m", "progress_pct"):
        value = record.get(key)
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(
                value) or value < 0:
            return f"has {key} {value!r}"
    events = record["events"]
    if not isinstance(events, list):
        return "has events that are not a list"
    for event in events:
        if not isinstance(event, dict) or event.get("kind") not in KIND_NAMES:
            return f"has an event of no known kind: {str(event)[:80]}"
    return None


def load_records(records_dir: Path, keys: Sequence[str]) -> list[dict[str, Any]]:
    """The records of the given (route, seed) keys, in that order."""
    records = []
    for key in keys:
        path = records_dir / f"{key}.json"
        try:
            record = json.loads(path.read_text())
        except (OSError, ValueError, RecursionError) as exc:
            raise PipelineError(f"evaluation record {path} is missing or corrupt: {exc}") from None
        problem = record_problem(record)
        if problem is not None:
            raise PipelineError(f"evaluation record {path} is corrupt: {problem}")
        records.append(record)
    return records


def event_counts(record: Mapping[str, Any]) -> dict[InfractionKind, int]:
    """Number of events per kind in a record."""
    counts: dict[InfractionKind, int] = {}
    for event in record.get("events", ()):
        kind = InfractionKind(event["kind"])
        counts[kind] = counts.get(kind, 0) + 1
    return counts


def record_tally(record: Mapping[str, Any]) -> RouteTally:
    """What scoring needs of a record: its drive, or for a failed run (status other than
    "ok") the failure, which scores RC 0 and DS 0 unless the run drove before it failed
    (an agent that raised mid-drive or in its destroy: its record has the drive, scored on
    what it drove).
    Records written before ``outside_m`` existed give it as ``outside_share`` of the route
    length."""
    route_id, seed = str(record["route_id"]), int(record["seed"])
    failure = None if record.get("status") == "ok" else str(record.get("status") or "failed")
    if failure is not None and not has_drive(record):
        return RouteTally(route_id=route_id, seed=seed,
                          length_m=float(record.get("length_m") or 0.0), progress_pct=0.0,
                          failure=failure)
    length_m = float(record["length_m"])
    outside_m = record.get("outside_m")
    if outside_m is None:
        outside_m = float(record["outside_share"]) * length_m
    return RouteTally(route_id=route_id, seed=seed, length_m=length_m,
                      progress_pct=min(100.0, float(record["progress_pct"])),
                      outside_m=float(outside_m), counts=event_counts(record),
                      failure=failure, drove=True)


def route_row(record: Mapping[str, Any]) -> dict[str, Any]:
    """One row of the per-route table: identity, status, scores [%] and counts."""
    row = {k: record.get(k) for k in ("key", "route_id", "town", "seed", "status", "error",
                                      "length_m", "end_reason", "sim_time_s", "wall_s",
                                      "keypoint_offroad_m", "blocked_by", "detour")}
    score = score_route(record_tally(record))
    row |= {name: getattr(score, name) for name in SCORE_NAMES}
    if has_drive(record):  # whole, or ended by the agent's crash
        counts = event_counts(record)
        row |= {kind.value: counts.get(kind, 0) for kind in InfractionKind}
    return row


def build_summary(run: Mapping[str, Any], records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Global scores over every record, a failed run counting as DS 0 and RC 0 or, where
    its agent crashed mid-drive, with what it had (mean over routes per seed, then mean
    and std over seeds), plus the per-route rows and the failed runs by status.
    PipelineError if no route drove."""
    ok = [r for r in records if r.get("status") == "ok"]
    failed = [r for r in records if r.get("status") != "ok"]
    if not any(has_drive(r) for r in records):
        first = failed[0] if failed else {}
        raise PipelineError(f"all {len(records)} evaluated routes failed; first: route "
                            f"{first.get('route_id')}: {first.get('error')}")
    stats = summarize_seeds([record_tally(r) for r in records])
    mean, std = stats["mean"], stats["std"]
    summary: dict[str, Any] = {"format": SUMMARY_FORMAT, **run}
    for name in SCORE_NAMES:
        summary[name] = mean[name]
        summary[f"{name}_std"] = std[name]
    summary["per_km"] = {k.value: mean[f"{k.value}_per_km"] for k, _ in RATE_COLUMNS}
    summary["per_km_std"] = {k.value: std[f"{k.value}_per_km"] for k, _ in RATE_COLUMNS}
    summary["km_driven"] = mean["km_driven"]
    summary["routes_total"] = len(records)
    summary["routes_ok"] = len(ok)
    summary["routes_failed"] = [{"key": r["key"], "status": r["status"], "error": r["error"]}
                                for r in failed]
    by_status: dict[str, int] = {}
    for r in failed:
        by_status[str(r["status"])] = by_status.get(str(r["status"]), 0) + 1
    summary["failed_runs"] = {"count": len(failed), "by_status": dict(sorted(by_status.items())),
                              "scored_as": "DS 0, RC 0, IS 100; an agent that crashed "
                                            "mid-drive or after it: on what it drove"}
    summary["per_km_definition"] = PER_KM_DEFINITION
    summary["mean"], summary["std"] = mean, std
    summary["per_seed"] = {str(k): v for k, v in stats["per_seed"].items()}
    summary["routes"] = [route_row(r) for r in records]
    summary["table"] = format_table(stats, table_label(str(run.get("agent", "agent"))))
    return summary


def write_summary(out: Path, run: Mapping[str, Any],
                  records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Build the summary; write OUT/summary.json, OUT/summary.csv (one row per seed plus
    mean and std) and OUT/routes.csv (one row per route and seed). Returns the summary."""
    summary = build_summary(run, records)
    write_json_atomic(out / "summary.json", summary)
    columns = list(summary["mean"])
    rows = [{"seed": seed, **values} for seed, values in summary["per_seed"].items()]
    rows += [{"seed": "mean", **summary["mean"]}, {"seed": "std", **summary["std"]}]
    _write_csv(out / "summary.csv", ["seed", *columns], rows)
    route_rows = summary["routes"]
    header = list(dict.fromkeys(k for row in route_rows for k in row))
    _write_csv(out / "routes.csv", header, route_rows)
    from pipeline.evaluation.page import write_page

    write_page(out, summary, run)
    return summary


def _write_csv(path: Path, header: list[str], rows: Sequence[Mapping[str, Any]]) -> None:
    buffer = io.StringIO(newline="")
    writer = csv.DictWriter(buffer, fieldnames=header, extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, buffer.getvalue())


LABEL_MAX = 24  # characters of the agent's name in the result table's first column


def table_label(agent: str) -> str:
    """A short name for the table's first column: a checkpoint by its folder and file
    (``run/last.pt``), anything longer than LABEL_MAX cut from the left (the summary keeps
    the whole spec under "agent")."""
    if "/" in agent and not agent.startswith("baseline:"):
        agent = "/".join(agent.rstrip("/").split("/")[-2:])
    return agent if len(agent) <= LABEL_MAX else "..." + agent[-(LABEL_MAX - 3):]
