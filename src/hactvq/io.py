"""Atomic outputs: a stage writes to a temporary sibling path and renames it into place.

An interrupted stage therefore leaves either the previous output or the new one, never a
half-written mix. Works for files and for directories (zarr stores).

A process killed with SIGKILL cannot clean up after itself, so temporary names carry the
writer's pid (`.<name>.tmp-<pid>-<rand>`): the next write of the same path removes the
leftovers of writers that are no longer alive. `.dvcignore` matches these names, so DVC never
hashes a leftover into `dvc.lock` in the meantime.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

_LEFTOVER = re.compile(r"^\.(?P<name>.+)\.(?:tmp|old)-(?P<pid>\d+)-[0-9a-f]{8}$")


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path next to `path`; on success it replaces `path` in one rename.

    On an exception the temporary output is removed and `path` is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_leftovers(path)
    tmp = _sibling(path, "tmp")
    try:
        yield tmp
        if not tmp.exists():
            raise FileNotFoundError(f"{tmp}: the writer produced no output for {path}")
        _replace(tmp, path)
    finally:
        _remove(tmp)


def remove_leftovers(path: str | Path) -> list[Path]:
    """Remove the temporary siblings of `path` left by writers that died; returns them."""
    path = Path(path)
    if not path.parent.is_dir():
        return []
    removed = []
    for p in path.parent.iterdir():
        m = _LEFTOVER.match(p.name)
        if m and m["name"] == path.name and not pid_alive(int(m["pid"])):
            _remove(p)
            removed.append(p)
    return removed


def _sibling(path: Path, kind: str) -> Path:
    return path.with_name(f".{path.name}.{kind}-{os.getpid()}-{uuid.uuid4().hex[:8]}")


def pid_alive(pid: int) -> bool:
    """Whether process `pid` of this machine is alive (this process is)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def _replace(tmp: Path, path: Path) -> None:
    if tmp.is_dir() and path.exists():
        # os.replace cannot swap a non-empty directory: move the old one aside first, so the
        # window without either is a single rename long.
        old = _sibling(path, "old")
        os.replace(path, old)
        os.replace(tmp, path)
        _remove(old)
    else:
        os.replace(tmp, path)


def _remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    elif p.exists() or p.is_symlink():
        p.unlink()


def write_json(path: str | Path, obj: Any, sort_keys: bool = False) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=2, sort_keys=sort_keys) + "\n")


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes, read in 1 MiB blocks."""
    return file_digest(path, "sha256")


def file_digest(path: str | Path, algorithm: str = "sha256") -> str:
    """A hashlib digest of a file's bytes, read in 1 MiB blocks (md5: DVC's hash of a file)."""
    h = hashlib.new(algorithm)
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def one_line(e: BaseException | str) -> str:
    """An error message with its whitespace and newlines collapsed: a stage prints one line."""
    return " ".join(str(e).split())


def check_writable(path: str | Path, directory: bool = False) -> None:
    """Raise a one-line ValueError unless `path` can be written: a file, or with `directory` a
    folder to create. Its nearest existing folder must take a new file (a probe, which a
    read-only disk or a path under a file refuses, root or not). Asked before the work that
    makes the output, so that no result is lost to a bad path at the end."""
    path = Path(path).absolute()
    if path.is_dir() and not directory:
        raise ValueError(f"{path}: is a directory, not a file to write")
    folder = path.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=f".{path.name}.probe-")
    except OSError as e:
        raise ValueError(f"{path}: cannot be written ({e.strerror}: {folder})") from None
    os.close(fd)
    os.unlink(probe)


def os_error_line(e: OSError) -> str:
    """`<path>: <reason>` of an OSError, one line (what a tool prints instead of a traceback)."""
    where = f"{e.filename}: " if e.filename else ""
    return one_line(f"{where}{e.strerror or e}")
