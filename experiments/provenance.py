"""Where a result came from: the git commit and the device (and, re-exported, the atomic
text writer that result files go through)."""

from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path

import jax

from o4a_jax.checkpoint import write_text_atomic

__all__ = ["device_name", "git_commit", "short_commit", "write_text_atomic"]

REPO = Path(__file__).resolve().parents[1]


def git_commit(repo: Path = REPO) -> str | None:
    """The commit this process's code came from: for this checkout, the one checked out when
    this module was imported, at the start of every experiment command (a results file written
    at the end of a long run must not name a commit made while it ran); for another ``repo``,
    the one checked out now.

    A commit whose working tree had uncommitted changes (to tracked files, or new files git
    does not ignore) is named ``<sha>-dirty``, as ``git describe --dirty`` does: the code that
    ran is then not the commit named. Where git cannot tell (no git, no repository) the bare
    commit is named.

    ``O4A_GIT_COMMIT`` in the environment wins: a working tree copied to another machine may
    carry a stale .git, so a remote run is told its commit by whoever sends it.
    """
    if os.environ.get("O4A_GIT_COMMIT"):
        return os.environ["O4A_GIT_COMMIT"]
    if Path(repo).resolve() == REPO:
        return _COMMIT_AT_IMPORT
    return _described(repo)


def short_commit(commit: str | None) -> str:
    """``git_commit``'s name shortened for prose: the sha's first 7 characters, keeping a
    ``-dirty`` mark; ``"unknown"`` where no commit could be read."""
    if commit is None:
        return "unknown"
    sha, dirty, _ = commit.partition("-dirty")
    return sha[:7] + dirty


def tree_dirty(repo: Path) -> bool | None:
    """Whether ``repo``'s working tree differs from its HEAD (``git status --porcelain``:
    changed tracked files or untracked files not ignored); None where git cannot tell."""
    try:
        done = subprocess.run(
            ["git", "-C", str(repo), "status", "--porcelain"],
            capture_output=True, text=True, timeout=30, check=False,
        )  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    return bool(done.stdout.strip()) if done.returncode == 0 else None


def _described(repo: Path) -> str | None:
    """``repo``'s HEAD commit, with ``-dirty`` appended when its tree has uncommitted changes."""
    commit = read_head(repo)
    if commit is not None and tree_dirty(repo):
        return commit + "-dirty"
    return commit


def read_head(repo: Path) -> str | None:
    """The commit checked out in ``repo`` now, read from .git (None if unreadable)."""
    git = Path(repo) / ".git"
    try:
        if git.is_file():  # a linked worktree: .git names its own git dir, refs live in common
            git = Path(git.read_text().split("gitdir:", 1)[1].strip())
        common = (
            git / (git / "commondir").read_text().strip() if (git / "commondir").is_file() else git
        )
        head = (git / "HEAD").read_text().strip()
        if not head.startswith("ref: "):
            return head
        ref = head[5:]
        if (common / ref).is_file():
            return (common / ref).read_text().strip()
        packed = common / "packed-refs"
        if packed.is_file():
            for line in packed.read_text().splitlines():
                if line.endswith(" " + ref):
                    return line.split()[0]
    except OSError:
        return None
    return None


_COMMIT_AT_IMPORT = _described(REPO)


def device_name(label: str = "auto") -> str:
    """``label`` unless "auto": then the GPU's name, or the CPU with its core count."""
    if label != "auto":
        return label
    dev = jax.devices()[0]
    if dev.platform == "cpu":
        return f"cpu ({os.cpu_count()} cores, {platform.processor() or platform.machine()})"
    return dev.device_kind


def cpu_model(cpuinfo: str | None = None) -> str:
    """The CPU's model name (``lscpu``'s "Model name") with its family and model numbers, read
    from /proc/cpuinfo (or ``cpuinfo``'s text): ``"AMD EPYC (family 25, model 1)"``. A bare
    name like "AMD EPYC" covers CPUs of twofold different speed; the family tells a Zen 3 from
    a Zen 4."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            cpuinfo = ""
    fields = {}
    for line in cpuinfo.splitlines():
        key, sep, value = line.partition(":")
        if not sep:
            if fields:
                break  # the first processor's block is enough
            continue
        fields.setdefault(key.strip().lower(), value.strip())
    name = fields.get("model name")
    if not name:
        return platform.processor() or platform.machine()
    numbers = [f"{k} {fields[k]}" for k in ("cpu family", "model") if fields.get(k)]
    return f"{name} ({', '.join(numbers).replace('cpu family', 'family')})" if numbers else name


def result_paths(out: Path, *suffixes: str) -> tuple[Path, ...]:
    """(OUT.json, OUT.md) for a tool's ``--out OUT`` (or OUT + each of ``suffixes``): the
    suffixes are appended, so a name with dots (``runs/decor0.5``) keeps them; an OUT given
    as ``x.json`` or ``x.md`` names the pair ``x.json``, ``x.md``."""
    out = Path(out)
    suffixes = suffixes or (".json", ".md")
    base = out.with_suffix("") if out.suffix in (".json", ".md") else out
    return tuple(base.with_name(base.name + suffix) for suffix in suffixes)
