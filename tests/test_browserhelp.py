"""The shared headless-browser fixture (tests/browserhelp.py) runs a real chromium: a page's script runs and
its DOM is read back (the fixture the /docs, /redoc and /ui tests build on)."""

from __future__ import annotations

import browserhelp


def test_flags_are_the_conventions():
    assert {"--headless", "--no-sandbox", "--disable-background-networking"} <= set(browserhelp.FLAGS)


def test_chromium_runs_a_script(page):
    page.set_content("<ul id=l></ul><script>for (const x of [3, 1, 2]) "
                     "document.getElementById('l').insertAdjacentHTML('beforeend', `<li>${x * x}</li>`)</script>")
    assert page.locator("li").all_inner_texts() == ["9", "1", "4"]
    assert "Chrome" in page.evaluate("navigator.userAgent")
