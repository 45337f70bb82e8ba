"""Nothing writes into the repository unless asked (issue 28, item 2; studies/outputs.py): every command that
writes files, run in its quick form in a clean clone of the working tree, leaves `git status --porcelain`
empty; its files go to --out (default ./<command>-out, announced); `--update-docs` writes the checkout's docs.

The clone is a `git clone` of this repository with the working tree's changes committed on top, so the code
under test is the code here; the commands run as `python -m studies.cli` from inside the clone (its own
studies/ first on sys.path), where the old commands wrote docs/solvers.md, docs/figures and docs/results."""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from studies import outputs

ROOT = Path(__file__).resolve().parents[2]
TINY_SWEEP = """name = "tiny"
[base]
robot = "paper-4pcw"
scenario = "paper"
duration = 2.0
criterion = "energy"
backend = "osqp"
[grid]
speed = [1.0, 2.0]
"""


def _git(cwd: Path, *args: str) -> str:
    env = {**os.environ, "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t", "GIT_COMMITTER_NAME": "t",
           "GIT_COMMITTER_EMAIL": "t@t"}
    return subprocess.run(["git", *args], cwd=cwd, env=env, check=True, capture_output=True, text=True).stdout


@pytest.fixture(scope="module")
def clone(tmp_path_factory) -> Path:
    """A clean clone of the working tree (HEAD plus the uncommitted and untracked files, committed)."""
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    dest = tmp_path_factory.mktemp("clone") / "repo"
    _git(ROOT.parent, "clone", "-q", str(ROOT), str(dest))
    changed = _git(ROOT, "ls-files", "-m", "-o", "-d", "--exclude-standard", "-z").split("\0")
    for rel in filter(None, changed):
        src, dst = ROOT / rel, dest / rel
        if src.exists():
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst)
        elif dst.exists():
            dst.unlink()
    _git(dest, "add", "-A")
    if _git(dest, "status", "--porcelain"):
        _git(dest, "commit", "-q", "-m", "working tree")
    assert _git(dest, "status", "--porcelain") == ""
    return dest


def _run(clone: Path, *argv: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(clone), "MPLBACKEND": "Agg"}
    p = subprocess.run([sys.executable, "-m", "studies.cli", *argv], cwd=clone, env=env, capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, f"{argv}: rc {p.returncode}\n{p.stderr[-3000:]}"
    return p


def _assert_clean(clone: Path, argv) -> None:
    assert _git(clone, "status", "--porcelain") == "", f"{argv} wrote into the repository"


# (argv, the folder it writes to by default, a file that must be there): each command's quick form
COMMANDS = [
    (["gpm-study", "--steps", "5", "--deltas", "0.1", "--criteria", "energy_zone"], "gpm-study-out",
     "gpm_plain_vs_scaled.png"),
    (["agree", "--subset", "300", "--backends", "osqp,clarabel", "--no-paper"], "agree-out", "agreement.md"),
    (["traction-study", "--quick", "--scenarios", "dash", "--no-progress"], "traction-study-out",
     "traction_study.json"),
    (["reproduce", "--duration", "3", "--no-iterations", "--no-progress"], "reproduce-out", "results.json"),
    (["bench", "--quick", "--section", "scaling", "--wheels", "2,4", "--steps", "6", "--backends", "osqp",
      "--profile", "never"], "bench-out", "scaling.png"),
    (["scenario", "--mcap", "--every", "100000"], "scenario-out", "paper.mcap"),
    (["fuzz-reference", "--cases", "2", "--targeted", "1", "--backends", "daqp"], "fuzz-reference-out", "report.md"),
]


def test_fast_sample_leaves_the_clone_clean(clone):
    argv, folder, name = COMMANDS[0]
    p = _run(clone, *argv)
    assert f"writing to {clone / folder}/" in p.stderr  # announced at the start
    assert (clone / folder / name).stat().st_size > 1000
    _assert_clean(clone, argv)


@pytest.mark.slow
@pytest.mark.parametrize("argv,folder,name", COMMANDS[1:], ids=[c[0][0] for c in COMMANDS[1:]])
def test_command_leaves_the_clone_clean(clone, argv, folder, name):
    shutil.rmtree(clone / folder, ignore_errors=True)
    _run(clone, *argv)
    assert (clone / folder / name).exists()
    _assert_clean(clone, argv)


@pytest.mark.slow
def test_sweep_replay_and_report_leave_the_clone_clean(clone, tmp_path):
    spec = tmp_path / "tiny.toml"
    spec.write_text(TINY_SWEEP)
    _run(clone, "sweep", str(spec), "--serial", "--no-progress")
    _run(clone, "sweep-report", "sweep-out")
    assert (clone / "sweep-out" / "summary.md").exists()
    _run(clone, "scenario", "--mcap", str(tmp_path / "p.mcap"), "--every", "100000")
    _run(clone, "replay", str(tmp_path / "p.mcap"), "--backend", "osqp", "--no-progress")
    assert (clone / "replay-out" / "p-osqp.mcap").exists()
    _assert_clean(clone, "sweep, sweep-report, replay")


def test_update_docs_regenerates_the_committed_page_unchanged(clone):
    """`bench --render docs/benchmarks.json --update-docs` (no measuring) rewrites docs/benchmarks.md's
    generated block and docs/figures/scaling.png from the committed record: what is committed is what the
    command makes (a page edited inside its block, or a stale figure, shows up in git status)."""
    _run(clone, "bench", "--render", "docs/benchmarks.json", "--update-docs")
    assert _git(clone, "status", "--porcelain") == ""
    md = clone / "docs" / "benchmarks.md"
    text = md.read_text()
    md.write_text(text.replace("| step_vs_bare_osqp |", "| step_vs_bare_osqp_edited |", 1))
    _run(clone, "bench", "--render", "docs/benchmarks.json", "--update-docs")
    assert md.read_text() == text  # the block is the command's: a hand edit inside it is replaced


def _args(**kw) -> argparse.Namespace:
    return argparse.Namespace(**{"out": None, "update_docs": False, **kw})


def test_default_folder_is_new_and_named_after_the_command(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    first = outputs.out_dir(_args(), "agree")
    assert first == tmp_path / "agree-out" and first.is_dir()
    assert outputs.out_dir(_args(), "agree") == tmp_path / "agree-out-2"
    assert outputs.out_dir(_args(out=str(tmp_path / "x")), "agree") == tmp_path / "x"
    assert f"writing to {first}/" in capsys.readouterr().err


def test_update_docs_refuses_a_partial_run():
    with pytest.raises(ValueError, match="partial .--quick"):
        outputs.refuse_partial(_args(update_docs=True), "--quick")
    outputs.refuse_partial(_args(update_docs=False), "--quick")  # without the flag a quick run is fine
    outputs.refuse_partial(_args(update_docs=True), None)


def test_every_file_writing_command_has_out_and_update_docs():
    """The same two flags on every command that writes committed docs (HELPERS.md "Conventions")."""
    from studies.cli import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    for name in ("agree", "traction-study", "reproduce", "gpm-study", "bench"):
        flags = {o for a in sub.choices[name]._actions for o in a.option_strings}
        assert {"--out", "--update-docs"} <= flags, name
    for name in ("sweep", "scenario"):
        assert "--out" in {o for a in sub.choices[name]._actions for o in a.option_strings}, name
    assert "--update-docs" in {o for a in sub.choices["sweep-report"]._actions for o in a.option_strings}
