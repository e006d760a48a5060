"""Provenance: a results file names the commit its process started from."""

from pathlib import Path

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
