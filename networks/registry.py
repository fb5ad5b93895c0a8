"""Where towns live and how to get one: built-in specs, user imports, caches.

Built-in towns are YAML specs in ``networks/specs/``; their nets are built on first use
into :func:`cache_dir` under a key that hashes the spec, the builder version and the
netconvert version, so editing a spec rebuilds it. User towns are imported once into
:func:`data_home` ``/towns/NAME/``. :func:`load_geometry` caches the derived
:class:`MapGeometry` in memory and on disk (data, not a pickle) keyed by the net's content.
"""

from __future__ import annotations

import dataclasses
import fcntl
import hashlib
import json
import logging
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from networks import netconvert
from networks.errors import NetFileError, TownNameError, UnknownTownError
from networks.files import atomic_write_json
from networks.geometry import MapGeometry
from networks.geometry_build import build_geometry, read_net
from networks.geometry_store import GeometryStoreError, load_geometry_file, save_geometry

Source = Literal["built-in", "opendrive", "sumo-net", "osm"]
SPEC_DIR = Path(__file__).resolve().parent / "specs"
GEOMETRY_VERSION = "3"  # bump when geometry_build changes what it derives
log = logging.getLogger(__name__)
_TOWN_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_-]{0,63}$")
_GEOMETRY: dict[str, MapGeometry] = {}


@dataclass(frozen=True, slots=True)
class TownFiles:
    """The files of one town: SUMO net, optional polygon additional, where it came from."""

    name: str
    net_path: Path
    poly_path: Path | None
    source: Source


def data_home() -> Path:
    """Per-user data directory (user towns): ``$SUMODRIVE_HOME`` or ~/.local/share/sumodrive."""
    env = os.environ.get("SUMODRIVE_HOME")
    return Path(env) if env else Path.home() / ".local" / "share" / "sumodrive"


def cache_dir() -> Path:
    """Cache of built towns and geometry pickles: ``$SUMODRIVE_CACHE`` or ~/.cache/sumodrive."""
    env = os.environ.get("SUMODRIVE_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "sumodrive"


def builtin_towns() -> list[str]:
    """Names of the built-in towns (one spec file each), sorted."""
    return sorted(p.stem for p in SPEC_DIR.glob("*.yaml"))


def user_towns() -> list[str]:
    """Names of the imported user towns, sorted."""
    root = data_home() / "towns"
    return sorted(p.parent.name for p in root.glob("*/town.json")) if root.is_dir() else []


def list_towns() -> list[str]:
    """Every town usable by name: built-in first, then user towns."""
    return builtin_towns() + user_towns()


@contextmanager
def _locked(path: Path) -> Iterator[None]:
    """Exclusive inter-process lock on ``path`` (workers may build the same town at once)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def builtin_key(name: str) -> str:
    """Cache key of a built-in town: hash of spec bytes + builder + netconvert versions."""
    from networks.builder import BUILDER_VERSION

    spec = (SPEC_DIR / f"{name}.yaml").read_bytes()
    h = hashlib.sha256(spec + BUILDER_VERSION.encode() + netconvert.version().encode())
    return h.hexdigest()[:16]


def _builtin_files(name: str) -> TownFiles:
    from networks.builder import build_town

    out = cache_dir() / "towns" / f"{name}-{builtin_key(name)}"
    files = TownFiles(name, out / f"{name}.net.xml", out / f"{name}.poly.xml", "built-in")
    if files.net_path.is_file():
        return files
    with _locked(cache_dir() / "towns" / f".{name}.lock"):
        if not files.net_path.is_file():
            tmp = Path(tempfile.mkdtemp(prefix=f".{name}-", dir=out.parent))
            try:
                build_town(SPEC_DIR / f"{name}.yaml", tmp)
                os.replace(tmp, out)
                for stale in out.parent.glob(f"{name}-*"):  # builds of older specs
                    if stale != out and stale.is_dir():
                        shutil.rmtree(stale, ignore_errors=True)
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
    return files


def _user_files(name: str) -> TownFiles:
    town_dir = data_home() / "towns" / name
    meta = json.loads((town_dir / "town.json").read_text())
    poly = town_dir / f"{name}.poly.xml"
    return TownFiles(name, town_dir / f"{name}.net.xml", poly if poly.is_file() else None,
                     meta["source"])


def town_files(name: str) -> TownFiles:
    """Files of a town by name; builds a built-in town on first use.

    Raises :class:`UnknownTownError` (listing the known towns) for any other name.
    """
    if name in builtin_towns():
        return _builtin_files(name)
    if name in user_towns():
        return _user_files(name)
    known = ", ".join(list_towns()) or "none"
    raise UnknownTownError(f"unknown town {name!r}; known towns: {known}")


def town_net_path(town: str) -> str:
    """Net file of a built-in or imported town (built on first use). UnknownTownError if none."""
    return str(town_files(town).net_path)


def _geometry_file(files: TownFiles) -> Path:
    h = hashlib.sha256(files.name.encode() + GEOMETRY_VERSION.encode())
    h.update(files.net_path.read_bytes())
    if files.poly_path is not None and files.poly_path.is_file():
        h.update(files.poly_path.read_bytes())
    return cache_dir() / "geometry" / f"{files.name}-{h.hexdigest()[:16]}.npz"


def load_geometry(name: str) -> MapGeometry:
    """The town's :class:`MapGeometry`, from memory, then the on-disk store (data, not a
    pickle: :mod:`networks.geometry_store`), then built. A stored file that does not load
    (truncated, planted, of an older format) is built again and replaced."""
    if name in _GEOMETRY:
        return _GEOMETRY[name]
    files = town_files(name)
    if not files.net_path.is_file():
        raise NetFileError(f"net file of town {name!r} is missing: {files.net_path}")
    stored = _geometry_file(files)
    geometry = None
    if stored.is_file():
        try:
            # the store is keyed by the net's content: a copy of the same net elsewhere
            # (another SUMODRIVE_HOME) shares it, so the net is where this town's is now
            geometry = dataclasses.replace(load_geometry_file(stored),
                                           net_path=str(files.net_path))
        except GeometryStoreError as exc:
            log.warning("%s; building the geometry again", exc)
    if geometry is None:
        geometry = build_geometry(name, files.net_path, files.poly_path)
        save_geometry(geometry, stored)
    _GEOMETRY[name] = geometry
    return geometry


def _check_new_name(name: str) -> None:
    if not _TOWN_NAME.match(name):
        raise TownNameError(
            f"invalid town name {name!r}: use letters, digits, '-' or '_', starting with a letter"
        )
    if name in builtin_towns():
        raise TownNameError(f"{name!r} is a built-in town; choose another name")


def import_town(
    name: str,
    *,
    opendrive: Path | str | None = None,
    sumo_net: Path | str | None = None,
    osm: Path | str | None = None,
    guess_sidewalks: bool = False,
) -> TownFiles:
    """Register a user town from exactly one source file; replaces an earlier import.

    OpenDRIVE and OSM go through netconvert (OSM buildings through polyconvert); a SUMO
    net is validated and copied, or re-run through netconvert when sidewalks are guessed.
    """
    _check_new_name(name)
    given = {"opendrive": opendrive, "sumo-net": sumo_net, "osm": osm}
    chosen = [(k, Path(v)) for k, v in given.items() if v is not None]
    if len(chosen) != 1:
        raise ValueError("give exactly one of opendrive, sumo_net, osm")
    source, src = chosen[0]
    if not src.is_file():
        raise NetFileError(f"{source} file not found: {src}")
    root = data_home() / "towns"
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}-", dir=root))
    try:
        net, poly = tmp / f"{name}.net.xml", tmp / f"{name}.poly.xml"
        netconvert.convert_source(source, src, net, poly, guess_sidewalks=guess_sidewalks)
        read_net(net)  # validates the result: a net with lanes
        meta = {"source": source, "original": str(src.resolve()),
                "guess_sidewalks": guess_sidewalks}
        atomic_write_json(tmp / "town.json", meta)
        final = root / name
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    _GEOMETRY.pop(name, None)
    return _user_files(name)
