"""/docs (Swagger UI) and /redoc (ReDoc) work offline (issue 28, item 5): in a real headless chromium
(tests/browserhelp.py) against a real uvicorn server, every request that leaves 127.0.0.1 is refused and
recorded; the pages must render from the package's own files and list the service's operations (compared
with the server's own /openapi.json)."""

from __future__ import annotations

from urllib.parse import urlparse

import httpx
import pytest


@pytest.fixture
def docs_server(server):
    return server  # tests/api/conftest.py's session server (real uvicorn, default settings)


def _offline(page) -> list[str]:
    """Refuse (and record) every request to anything but the local server."""
    outside: list[str] = []

    def route(r):
        host = urlparse(r.request.url).hostname
        if host in ("127.0.0.1", "localhost") or r.request.url.startswith(("data:", "blob:")):
            r.continue_()
        else:
            outside.append(r.request.url)
            r.abort()

    page.route("**/*", route)
    return outside


def _operations(url: str) -> set[tuple[str, str]]:
    spec = httpx.get(url + "/openapi.json", timeout=30).json()
    return {(m.upper(), p) for p, ops in spec["paths"].items() for m in ops}


def test_swagger_ui_renders_offline_and_lists_the_operations(page, docs_server):
    outside = _offline(page)
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(docs_server.url + "/docs")
    page.wait_for_selector(".opblock-summary-path", timeout=90_000)
    shown = {(b.locator(".opblock-summary-method").inner_text().strip(),
              b.locator(".opblock-summary-path").inner_text().strip().replace("\u200b", ""))
             for b in page.locator(".opblock").all()}
    assert shown == _operations(docs_server.url)
    assert page.locator(".info .title").first.inner_text().startswith("pcw-allocator")
    assert not outside and not errors, (outside, errors)


def test_redoc_renders_offline_and_lists_the_operations(page, docs_server):
    outside = _offline(page)
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(docs_server.url + "/redoc")
    page.wait_for_selector("[data-section-id^='tag/'], [data-section-id^='operation/']", timeout=90_000)
    text = page.locator("body").inner_text()
    for method, path in _operations(docs_server.url):
        assert path in text, (method, path)
    assert not outside and not errors, (outside, errors)
