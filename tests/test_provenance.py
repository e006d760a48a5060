"""Provenance: a results file names the commit its process started from."""

import shutil
import subprocess
from pathlib import Path

import pytest

from experiments import provenance


def _fake_repo(root, commit):
    (root / ".git" / "refs" / "heads").mkdir(parents=True, exist_ok=True)
    (root / ".git" / "HEAD").write_text("ref: refs/heads/main\n")
    (root / ".git" / "refs" / "heads" / "main").write_text(commit + "\n")


def test_commit_is_read_at_start_not_at_the_end_of_a_run(tmp_path, monkeypatch):
    monkeypatch.delenv("O4A_GIT_COMMIT", raising=False)
    started = provenance.git_commit()
    assert started == provenance._COMMIT_AT_IMPORT
    # a commit made while a long run goes on does not change what the run reports
    monkeypatch.setattr(provenance, "read_head", lambda repo: "made-while-running")
    assert provenance.git_commit() == started
    monkeypatch.undo()
    # another repository is read as it is now; the environment wins over both
    _fake_repo(tmp_path, "a" * 40)
    assert provenance.git_commit(tmp_path) == "a" * 40
    _fake_repo(tmp_path, "b" * 40)
    assert provenance.git_commit(tmp_path) == "b" * 40
    monkeypatch.setenv("O4A_GIT_COMMIT", "c" * 40)
    assert provenance.git_commit() == "c" * 40 == provenance.git_commit(tmp_path)


@pytest.mark.skipif(shutil.which("git") is None, reason="needs the git command")
def test_a_tree_with_uncommitted_changes_is_named_dirty(tmp_path, monkeypatch):
    monkeypatch.delenv("O4A_GIT_COMMIT", raising=False)
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path))  # git looks no further up
    repo = tmp_path / "repo"
    repo.mkdir()

    def git(*args):
        subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True)

    git("init", "-q")
    (repo / ".gitignore").write_text("runs/\n")
    (repo / "code.py").write_text("x = 1\n")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "c")
    head = provenance.read_head(repo)
    assert head and len(head) == 40 and provenance.git_commit(repo) == head
    (repo / "runs").mkdir()
    (repo / "runs" / "out.json").write_text("{}")  # ignored output leaves the tree clean
    assert provenance.tree_dirty(repo) is False and provenance.git_commit(repo) == head
    (repo / "code.py").write_text("x = 2\n")  # a changed tracked file
    assert provenance.git_commit(repo) == head + "-dirty"
    git("checkout", "-q", "code.py")
    (repo / "new.py").write_text("")  # a new file git would commit
    assert provenance.git_commit(repo) == head + "-dirty"
    assert provenance.short_commit(head + "-dirty") == head[:7] + "-dirty"  # prose keeps the mark
    assert provenance.short_commit(head) == head[:7] and provenance.short_commit(None) == "unknown"
    # not a repository git knows: it cannot tell, and the bare commit read from .git is named
    _fake_repo(tmp_path / "fake", "d" * 40)
    assert provenance.tree_dirty(tmp_path / "fake") is None
    assert provenance.git_commit(tmp_path / "fake") == "d" * 40


def test_result_paths_keep_dotted_names():
    from experiments.provenance import result_paths

    assert result_paths(Path("runs/decor0.5")) == (
        Path("runs/decor0.5.json"),
        Path("runs/decor0.5.md"),
    )
    assert result_paths(Path("runs/decor0.0")) != result_paths(Path("runs/decor0.5"))
    assert result_paths(Path("r/x.json")) == (Path("r/x.json"), Path("r/x.md"))
    assert result_paths(Path("r/x.md")) == (Path("r/x.json"), Path("r/x.md"))
    assert result_paths(Path("r/m0.5"), ".png") == (Path("r/m0.5.png"),)


def test_cpu_model_names_the_family_and_model():
    text = "processor\t: 0\ncpu family\t: 25\nmodel\t\t: 1\nmodel name\t: AMD EPYC\n\n"
    text += "processor\t: 1\ncpu family\t: 26\n"  # the first block's numbers are taken
    assert provenance.cpu_model(text) == "AMD EPYC (family 25, model 1)"
    assert provenance.cpu_model("model name\t: Intel(R) Xeon(R)\n") == "Intel(R) Xeon(R)"
    assert provenance.cpu_model("")  # no cpuinfo: the platform's name, never empty
