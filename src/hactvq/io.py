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
        if m and m["name"] == path.name and not _alive(int(m["pid"])):
            _remove(p)
            removed.append(p)
    return removed


def _sibling(path: Path, kind: str) -> Path:
    return path.with_name(f".{path.name}.{kind}-{os.getpid()}-{uuid.uuid4().hex[:8]}")


def _alive(pid: int) -> bool:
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


def write_json(path: str | Path, obj: Any) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=2, sort_keys=False) + "\n")


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def one_line(e: BaseException | str) -> str:
    """An error message with its whitespace and newlines collapsed: a stage prints one line."""
    return " ".join(str(e).split())
