"""Files every package writes, written one safe way: atomic replacement under a unique
temporary name, readable permissions, one run per output folder, and ids made file names.

- :func:`atomic_write_bytes` writes through a temporary file beside the target (a unique
  ``mkstemp`` name, so two writers never share one) and renames it into place, so a reader
  or a killed run never sees half a file. The result gets the permissions a plain
  ``open()`` would give (0666 less the umask), not mkstemp's 0600.
- :class:`OutputLock` holds an exclusive lock on ``DIR/.sumodrive.lock`` for the duration
  of a run; a second run into the same folder fails at once, naming the holder's PID. The
  kernel drops the lock when the holder dies, so a killed run never leaves it stale.
- :func:`safe_file_stem` turns an id from a user's file (a route id) into a name that
  stays inside its folder whatever the id holds.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import re
import tempfile
import unicodedata
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import yaml

from networks.errors import SumodriveError

LOCK_NAME = ".sumodrive.lock"
MAX_STEM_CHARS = 80  # well below NAME_MAX (255 bytes) with prefixes and suffixes added
_SAFE = re.compile(r"[^A-Za-z0-9_.-]+")


class OutputInUseError(SumodriveError):
    """Another run holds the output folder."""


def load_json_object(path: Path, error: type[Exception]) -> dict[str, Any]:
    """A JSON file that must hold an object (a run's or a dataset's own file), or ``error``
    naming the file: bad text or JSON, nesting too deep for the parser, another type."""
    try:
        data = json.loads(Path(path).read_text())
    except (ValueError, RecursionError) as exc:
        raise error(f"{path} is corrupt: {type(exc).__name__}: {exc}") from None
    if not isinstance(data, dict):
        raise error(f"{path} is corrupt: not a JSON object")
    return data


class ForeignFolderError(SumodriveError):
    """The output folder holds files that no run of this kind wrote."""


def refuse_foreign_folder(folder: Path, ours: Callable[[Path], bool], what: str) -> None:
    """ForeignFolderError when ``folder`` holds entries (other than the lock) and
    ``ours(folder)`` says no earlier run of this kind wrote it: a run would overwrite or mix
    with files it did not write. A missing or empty folder is fine."""
    if not folder.is_dir():
        return
    entries = sorted(p.name for p in folder.iterdir() if p.name != LOCK_NAME)
    if entries and not ours(folder):
        shown = ", ".join(entries[:3]) + (", ..." if len(entries) > 3 else "")
        raise ForeignFolderError(f"{folder} holds files no {what} wrote ({shown}); choose an "
                                 f"empty or new --out")


class InputFileError(SumodriveError):
    """A file a user gave that no parser should take: too large, too deeply nested, with
    YAML aliases or XML entity declarations (the shapes of expansion bombs)."""


MAX_CONFIG_BYTES = 1 << 20  # a YAML config; ours are a few KB
MAX_YAML_DEPTH = 32
XML_HEAD_BYTES = 1 << 16  # where a DOCTYPE with entity declarations would stand


class _BoundedYamlLoader(yaml.SafeLoader):
    """SafeLoader that refuses aliases (a kilobyte of nested aliases expands to gigabytes)
    and nesting deeper than MAX_YAML_DEPTH."""

    depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            mark = self.peek_event().start_mark
            raise InputFileError(f"{self.name}:{mark.line + 1}: YAML aliases are not accepted")
        self.depth += 1
        try:
            if self.depth > MAX_YAML_DEPTH:
                raise InputFileError(f"{self.name}: nested deeper than {MAX_YAML_DEPTH} levels")
            return super().compose_node(parent, index)
        finally:
            self.depth -= 1


def load_yaml(path: Path, max_bytes: int = MAX_CONFIG_BYTES) -> Any:
    """A YAML file a user gave, with limits: at most ``max_bytes``, no aliases, bounded
    nesting. InputFileError beyond them, ValueError on malformed YAML (one line)."""
    path = Path(path)
    if path.stat().st_size > max_bytes:
        raise InputFileError(f"{path}: {path.stat().st_size} bytes, more than a config may "
                             f"hold ({max_bytes})")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise InputFileError(f"{path}: not a text file ({exc.reason} at byte {exc.start})"
                             ) from None
    loader = _BoundedYamlLoader(text)
    loader.name = str(path)
    try:
        return loader.get_single_data()
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: not valid YAML ({' '.join(str(exc).split())})") from None
    finally:
        loader.dispose()


def refuse_xml_entities(path: Path) -> None:
    """InputFileError when an XML file declares entities (the entity-expansion bomb: a few
    KB that expand to gigabytes in netconvert or any other parser). Maps and route files
    never need them."""
    with open(path, "rb") as handle:
        head = handle.read(XML_HEAD_BYTES).upper()
    doctype = head.find(b"<!DOCTYPE")
    subset = doctype >= 0 and re.match(rb"<!DOCTYPE[^\[>]*\[", head[doctype:]) is not None
    if subset or b"<!ENTITY" in head:
        raise InputFileError(f"{path}: declares XML entities (a DOCTYPE with an internal "
                             "subset), which maps and route files never need")


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _read_umask()  # read once: setting it to read it is not thread-safe


def atomic_write_bytes(path: Path, write: Callable[[IO[bytes]], Any]) -> None:
    """Call ``write(file)`` on a uniquely named temporary file beside ``path``, then rename
    it into place with the permissions of a plain ``open()``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            write(handle)
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, lambda handle: handle.write(text.encode()))


def atomic_write_json(path: Path, data: Any) -> None:
    atomic_write_text(path, json.dumps(data, indent=2))


def temporary_sibling(path: Path) -> Path:
    """A unique, not yet existing name beside ``path`` for writers that need a path rather
    than a file object (OpenCV, matplotlib, torch); rename it into place when done."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.close(fd)
    return Path(tmp)


def replace_into(tmp: Path, path: Path) -> None:
    """Give ``tmp`` plain-open permissions and rename it onto ``path``."""
    os.chmod(tmp, 0o666 & ~_UMASK)
    os.replace(tmp, path)


def safe_file_stem(name: str) -> str:
    """A file name stem for an id: letters, digits, ``_``, ``.`` and ``-`` kept, every other
    run of characters (path separators, control and bidi characters, spaces) turned into
    ``_``, no leading dot, at most MAX_STEM_CHARS characters. An id that had to change gets
    a short hash of the original appended, so two ids never share a file. Same id, same
    stem. ValueError for an empty id."""
    if not name:
        raise ValueError("an empty id cannot name a file")
    cleaned = _SAFE.sub("_", unicodedata.normalize("NFKC", name)).lstrip(".") or "_"
    if cleaned == name and len(name) <= MAX_STEM_CHARS:
        return name
    digest = hashlib.sha1(name.encode("utf-8", "surrogatepass")).hexdigest()[:10]
    return f"{cleaned[:MAX_STEM_CHARS - 11]}-{digest}"


class OutputLock:
    """``with OutputLock(dir):`` holds ``dir``'s lock; OutputInUseError when another live
    process holds it. Creates ``dir``, and removes it again when the run fails before
    writing anything into the folder it made."""

    def __init__(self, folder: Path, what: str = "run") -> None:
        self.folder = Path(folder)
        self.what = what
        self._fd: int | None = None
        self._created = False

    def __enter__(self) -> OutputLock:
        self._created = not self.folder.exists()
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.folder / LOCK_NAME
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise OutputInUseError(f"{self.folder} is in use by another {self.what} "
                                   f"(PID {holder}); wait for it or choose another --out"
                                   ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 trace: TracebackType | None) -> None:
        if self._fd is None:
            return
        if (kind is not None and self._created and self.folder.is_dir()
                and os.listdir(self.folder) == [LOCK_NAME]):
            (self.folder / LOCK_NAME).unlink(missing_ok=True)
            self.folder.rmdir()
        os.close(self._fd)  # closing drops the lock; the file stays for the next run
        self._fd = None
