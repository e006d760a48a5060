"""Where a result came from: the git commit and the device (and, re-exported, the atomic
text writer that result files go through)."""

from __future__ import annotations

import os
import platform
from pathlib import Path

import jax

from o4a_jax.checkpoint import write_text_atomic

__all__ = ["device_name", "git_commit", "write_text_atomic"]

REPO = Path(__file__).resolve().parents[1]


def git_commit(repo: Path = REPO) -> str | None:
    """The checked-out commit, read from .git without running git (the GPU machine has none).

    ``O4A_GIT_COMMIT`` in the environment wins: a working tree copied to another machine may
    carry a stale .git, so a remote run is told its commit by whoever sends it.
    """
    if os.environ.get("O4A_GIT_COMMIT"):
        return os.environ["O4A_GIT_COMMIT"]
    git = repo / ".git"
    try:
        head = (git / "HEAD").read_text().strip()
        if not head.startswith("ref: "):
            return head
        ref = head[5:]
        if (git / ref).is_file():
            return (git / ref).read_text().strip()
        packed = git / "packed-refs"
        if packed.is_file():
            for line in packed.read_text().splitlines():
                if line.endswith(" " + ref):
                    return line.split()[0]
    except OSError:
        return None
    return None


def device_name(label: str = "auto") -> str:
    """``label`` unless "auto": then the GPU's name, or the CPU with its core count."""
    if label != "auto":
        return label
    dev = jax.devices()[0]
    if dev.platform == "cpu":
        return f"cpu ({os.cpu_count()} cores, {platform.processor() or platform.machine()})"
    return dev.device_kind
