"""Thin wrappers around SUMO's netconvert and polyconvert executables."""

from __future__ import annotations

import functools
import importlib.metadata
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

from networks.errors import NetFileError
from networks.files import atomic_write_json, refuse_xml_entities

TOOL_TIMEOUT_S = 900.0  # CARLA's largest map converts in ~1 min here; a bomb runs for hours
# Pedestrian infrastructure options shared by every conversion that wants walkers.
PEDESTRIAN_OPTIONS = ("--crossings.guess", "true", "--walkingareas", "true")
# Keep SUMO's geometry deterministic and comparable to CARLA's: no turnarounds except at
# dead ends (the CARLA nets in ../shared were converted with the same option).
COMMON_OPTIONS = ("--no-turnarounds.except-deadend", "true", "--no-warnings", "true")


def sumo_bin_dirs() -> list[str]:
    """Where SUMO's executables live besides PATH: the eclipse-sumo package's bin folder
    and this interpreter's (a venv used without activating it has them there)."""
    dirs = [os.path.dirname(os.path.abspath(sys.executable))]
    try:
        import sumo  # the eclipse-sumo package

        dirs.insert(0, os.path.join(sumo.SUMO_HOME, "bin"))
    except ImportError:
        pass
    return dirs


def _tool(name: str) -> str:
    """Path of a SUMO executable: PATH first, then :func:`sumo_bin_dirs`."""
    path = shutil.which(name) or next(
        (p for d in sumo_bin_dirs() if (p := shutil.which(name, path=d))), None)
    if path is None:
        raise NetFileError(f"{name} not found on PATH (install eclipse-sumo)")
    return path


@functools.cache
def version() -> str:
    """First line of ``netconvert --version`` (part of every built-in town's cache key).

    Running netconvert costs ~0.2 s, so the answer is memoised on disk next to the town
    cache, keyed by the executable's path, size and mtime and the eclipse-sumo version.
    """
    from networks.registry import cache_dir

    exe = Path(_tool("netconvert")).resolve()
    st = exe.stat()
    try:
        wheel = importlib.metadata.version("eclipse-sumo")
    except importlib.metadata.PackageNotFoundError:
        wheel = "none"
    stamp = f"{exe}:{st.st_size}:{st.st_mtime_ns}:{wheel}"
    memo = cache_dir() / "netconvert_version.json"
    try:
        saved = json.loads(memo.read_text())
        if saved.get("stamp") == stamp:
            return str(saved["version"])
    except (OSError, ValueError, KeyError):
        pass
    out = subprocess.run([str(exe), "--version"], capture_output=True, text=True)
    found = out.stdout.splitlines()[0].strip() if out.stdout else "unknown"
    atomic_write_json(memo, {"stamp": stamp, "version": found})
    return found


def _last_error(stderr: str) -> str:
    lines = [ln.strip() for ln in stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("Error")]
    return (errors or lines or ["no output"])[0]


def run(tool: str, args: list[str], what: str) -> None:
    """Run netconvert/polyconvert; a failure, or a run longer than ``SUMODRIVE_TOOL_TIMEOUT_S``
    (default TOOL_TIMEOUT_S), becomes one-line :class:`NetFileError`."""
    timeout_s = float(os.environ.get("SUMODRIVE_TOOL_TIMEOUT_S", TOOL_TIMEOUT_S))
    try:
        proc = subprocess.run([_tool(tool), *args], capture_output=True, text=True,
                              timeout=timeout_s)
    except subprocess.TimeoutExpired:
        raise NetFileError(f"{tool} took more than {timeout_s:g} s on {what}; stopped "
                           "(SUMODRIVE_TOOL_TIMEOUT_S sets the limit)") from None
    if proc.returncode != 0:
        raise NetFileError(f"{tool} rejected {what}: {_last_error(proc.stderr)}")


def _typemap(name: str) -> Path | None:
    try:
        import sumo  # the eclipse-sumo wheel
    except ImportError:
        return None
    path = Path(sumo.SUMO_HOME) / "data" / "typemap" / name
    return path if path.is_file() else None


def convert_source(
    source: str, src: Path, net: Path, poly: Path, *, guess_sidewalks: bool
) -> None:
    """Turn a user's map (``opendrive``, ``sumo-net`` or ``osm``) into ``net`` (+ ``poly``).
    A map that declares XML entities is refused before any parser sees it."""
    refuse_xml_entities(src)
    ped = ["--sidewalks.guess", "true", *PEDESTRIAN_OPTIONS] if guess_sidewalks else []
    if source == "sumo-net" and not guess_sidewalks:
        from networks.geometry_build import read_net

        read_net(src)
        shutil.copyfile(src, net)
        return
    flag = {"opendrive": "--opendrive-files", "sumo-net": "--sumo-net-file",
            "osm": "--osm-files"}[source]
    extra: list[str] = []
    if source == "osm":
        extra = ["--geometry.remove", "true", "--ramps.guess", "true", "--junctions.join", "true",
                 "--tls.guess-signals", "true", "--tls.join", "true"]
    if source == "opendrive" and guess_sidewalks:
        # Import the map's own sidewalk lanes (CARLA's maps have them); guess the rest.
        maps = [_typemap(n) for n in ("opendriveNetconvert.typ.xml",
                                      "opendriveNetconvertPedestrians.typ.xml")]
        if all(m is not None for m in maps):
            extra = ["--type-files", ",".join(str(m) for m in maps)]
    run("netconvert", [flag, str(src), *COMMON_OPTIONS, *extra, *ped, "-o", str(net)],
        f"{source} file {src}")
    if source == "osm":
        typemap = _typemap("osmPolyconvert.typ.xml")
        args = ["--osm-files", str(src), "--net-file", str(net), "--all-attributes", "true",
                "-o", str(poly)]
        run("polyconvert", args + (["--type-file", str(typemap)] if typemap else []),
            f"osm file {src}")
