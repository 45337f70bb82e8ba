"""Every shell and Python example of README.md and docs/*.md runs, and what the pages show as output is what
it prints now (issue 28, item 4). How each block runs and how outputs are compared: tests/docexamples.py's
docstring. One test per runnable block, `PAGE:LINE`; a page's blocks run in page order in one namespace and
one work directory (a test run alone first runs the page's earlier blocks, the slow ones excepted)."""

from __future__ import annotations

import subprocess

import pytest

import docexamples
from docexamples import PAGES, PageRun, matches, parse_page

BLOCKS = {page: parse_page(page) for page in PAGES}
# blocks that cannot run here at all, each with its reason in the page (an install, the suite itself, a
# cluster); the slow and parse-only ones still run, in part
MAX_SKIPS = 6


def _git_status() -> str | None:
    try:
        return subprocess.run(["git", "status", "--porcelain"], cwd=docexamples.ROOT, capture_output=True, text=True,
                              check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None


STATUS_BEFORE = _git_status()


def _params():
    for page, blocks in BLOCKS.items():
        for k, b in enumerate(blocks):
            if not b.runnable:
                continue
            marks = [pytest.mark.slow] if "slow" in b.flags else []
            if b.skip is not None:
                marks.append(pytest.mark.skip(reason=f"{b.id}: {b.skip}"))
            yield pytest.param(page, k, id=b.id, marks=marks)


@pytest.fixture(scope="module")
def runs():
    started: dict[str, PageRun] = {}
    yield started
    for run in started.values():
        run.close()
    docexamples.stop_shared_server()


@pytest.mark.parametrize("page,index", list(_params()))
def test_example(runs, page, index):
    run = runs.get(page) or runs.setdefault(page, PageRun(page))
    try:
        run.run(index, include_slow=False)
    finally:
        last = max(k for k, b in enumerate(run.blocks) if b.runnable)
        if index == last:  # the page is done: its servers and work directory go
            runs.pop(page).close()


def test_skips_are_few_and_each_says_why():
    skipped = [b for blocks in BLOCKS.values() for b in blocks if b.runnable and b.skip is not None]
    assert len(skipped) <= MAX_SKIPS, [b.id for b in skipped]
    for b in skipped:
        assert len(b.skip.split()) >= 4, f"{b.id}: say why it cannot run here: {b.skip!r}"
    runnable = [b for blocks in BLOCKS.values() for b in blocks if b.runnable]
    assert len(runnable) >= 40  # the pages' examples were found (the lexer did not miss the fences)


def test_every_page_is_read():
    assert "README.md" in BLOCKS and "docs/api.md" in BLOCKS and len(BLOCKS) >= 14


def test_python_outputs_are_paired_with_their_blocks():
    """A ```text block after "prints" is the output of the python block before it (here: docs/api.md's two)."""
    paired = [b.id for blocks in BLOCKS.values() for b in blocks if b.output is not None]
    assert len(paired) >= 2, paired


@pytest.mark.parametrize("shown,actual", [
    ('{"solve_time_ms": 1.74, "iterations": 200}', '{"solve_time_ms":0.3,"iterations":200}'),  # a timing, spacing
    ("round trip: p50 1.177 ms, p99 3.345 ms", "round trip: p50 0.9 ms, p99 12.0 ms"),
    ("[5.2974, 3.55e-15]", "[5.2974000000000006, 7.1e-15]"),  # within 1e-9 + 1e-6 |x|
    ("first\n...\nlast 1.0", "first\nmiddle 1\nmore 2\nlast 1.0"),  # `...` stands for anything
    ('x_seconds_sum{a="b"} 0.14', 'x_seconds_sum{a="b"} 0.02'),
    ("allocating: 100%|####| 3/3\ndone", "done"),  # progress bars dropped
])
def test_outputs_that_match(shown, actual):
    assert matches(shown, actual) is None


@pytest.mark.parametrize("shown,actual", [
    ('{"iterations": 200}', '{"iterations": 201}'),  # counts are exact
    ("[0.2074]", "[0.2075]"),  # 5e-4 relative: a changed answer
    ("status: optimal", "status: saturated"),
    ("1257 steps", "12570 steps"),
    ('x_seconds_count{a="b"} 1.0', 'x_seconds_count{a="b"} 2.0'),  # a count beside a time is no time
    ("a\nb", "a"),
])
def test_outputs_that_do_not_match(shown, actual):
    assert matches(shown, actual) is not None


def test_examples_left_the_repository_clean():
    """Runs last in this module: every block ran in a temporary directory (--update-docs ones included)."""
    if STATUS_BEFORE is None:
        pytest.skip("not a git checkout")
    assert _git_status() == STATUS_BEFORE
