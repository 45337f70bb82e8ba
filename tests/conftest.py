"""Shared test fixtures and robot generators."""

from __future__ import annotations

import pytest

from allocator import load_robot


@pytest.fixture(scope="session")
def slow_stride() -> int:
    """The seed stride of the long corpus loops marked slow: a sample of every 4th case (the suite stays near 15
    min on two cores), every case with PCW_SLOW_FULL=1 (README, "Tests")."""
    import os

    return 1 if os.environ.get("PCW_SLOW_FULL") == "1" else 4


@pytest.fixture(scope="session")
def paper_robot():
    return load_robot("paper-4pcw")


@pytest.fixture(scope="module")
def browser():
    """A real headless chromium (tests/browserhelp.py), shared by a module's browser tests; skipped only
    outside CI when chromium or playwright is missing (in CI, CI=true, that is a failure). Module scope, not
    session: playwright's sync API keeps an asyncio event loop running in the main thread while it is open,
    and every later test that calls asyncio.run() (the bench's, the HTTP tests' clients) would then fail."""
    import os

    import browserhelp

    why = browserhelp.missing()
    if why:
        if os.environ.get("CI"):
            pytest.fail(f"browser tests: {why}")
        pytest.skip(why)
    with browserhelp.launch() as b:
        yield b


@pytest.fixture
def page(browser):
    """A fresh page (own context: no cookies or storage shared between tests)."""
    context = browser.new_context()
    try:
        yield context.new_page()
    finally:
        context.close()
