"""Resuming work another run started: its settings must be the ones it was started with.

A run (a collection, a training) stores its settings when it starts; a resumed run
compares its own with them, key by key, and refuses the first that differs, since the
results already on disk would not be what the new settings make.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any


def changed_setting(stored: Mapping[str, Any], now: Mapping[str, Any], *,
                    defaults: Mapping[str, Any] | None = None, paths: Iterable[str] = ()
                    ) -> tuple[str, Any, Any] | None:
    """The first key of ``now`` whose value differs from ``stored``'s, as (key, stored
    value, value now); None when all agree. A key that ``stored`` lacks (it was written
    before the setting existed) takes its value from ``defaults``; the keys in ``paths``
    compare as resolved file paths (``r.xml`` and ``./r.xml`` are one file)."""
    defaults = defaults or {}
    paths = frozenset(paths)
    for key, value in now.items():
        before = stored.get(key, defaults.get(key))
        if key in paths:
            before, value = _resolved(before), _resolved(value)
        if before != value:
            return key, before, value
    return None


def flat(settings: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested settings as one level of ``outer.inner`` keys (so a change names its field)."""
    out: dict[str, Any] = {}
    for key, value in settings.items():
        if isinstance(value, Mapping):
            out |= flat(value, f"{prefix}{key}.")
        else:
            out[f"{prefix}{key}"] = value
    return out


def _resolved(path: Any) -> Any:
    return None if path is None else str(Path(str(path)).resolve())
