"""Dataset statistics (``dataset stats``): size, manoeuvre shares and still frames of a
collected dataset, read through the shard format of :mod:`sensors.shards`."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

from pipeline.routes.report import SHARE_GROUPS
from sensors.shards import load_shard, read_manifest, still_frames


def dataset_stats(root: Path) -> dict[str, Any]:
    """#images, #routes and maneuver shares [% of frames] like the paper's Tab. 1 (lane
    changes count as follow lane, as in ``routes stats``), and how many frames stand and
    how many are start-ups (:func:`still_frames`; read from the shards)."""
    manifest = read_manifest(root)
    shards = manifest["shards"]
    totals: Counter[str] = Counter()
    standing = startups = 0
    for shard in shards:
        totals.update(shard["commands"])
        a = load_shard(root, shard["file"], ("speed", "waypoints"), shard.get("sha256"))
        stands, starts = still_frames(a["speed"], a["waypoints"], a.get("view_offset"))
        standing, startups = standing + int(stands.sum()), startups + int(starts.sum())
    frames = sum(s["frames"] for s in shards)
    denominator = frames or 1
    return {
        "images": frames,
        "routes": len(shards),
        "standing": standing,
        "startups": startups,
        "towns": sorted({s["town"] for s in shards}),
        "shares_pct": {
            group: 100.0 * sum(totals[o.name] for o in options) / denominator
            for group, options in SHARE_GROUPS.items()
        },
    }

