"""Where an artifact came from: the git commit of the code that produced it."""

from __future__ import annotations

import os
import subprocess


def git_commit(cwd: str | os.PathLike | None = None) -> str | None:
    """HEAD's sha (suffix "-dirty" when tracked files differ from it), or None outside git."""
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, timeout=10
        )
        if sha.returncode != 0:
            return None
        dirty = subprocess.run(
            ["git", "diff", "--quiet", "HEAD", "--"], cwd=cwd, capture_output=True, timeout=30
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    return sha.stdout.strip() + ("-dirty" if dirty.returncode == 1 else "")
