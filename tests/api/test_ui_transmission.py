"""The page (GET /ui) with a transmission robot (issue 30), in Debian's chromium: the bars are the motors'
torques (titled so), equal to /v1/allocate's for the same input, and the contact forces drawn are the
joints' (G^T tau_m)."""

from __future__ import annotations

import httpx
import numpy as np
from test_ui_page import Page, shots  # noqa: F401  (the page's tab helper and screenshots; `browser`: tests/conftest.py)


def test_a_coupled_robot_shows_motor_torques_equal_to_allocate(browser, server, shots):  # noqa: F811  (shots: the imported fixture)
    tab = Page(browser, server.url)
    try:
        tab.page.goto(server.url + "/ui")
        tab.wait("document.querySelectorAll('#bars .val').length === 8")
        tab.choose("#backend", "clarabel")
        tab.choose("#robot-select", "coupled-4pcw")
        tab.wait("window.pcwUi.desc && window.pcwUi.desc.name === 'coupled-4pcw'")
        inp = tab.settled()
        assert tab.js("document.getElementById('bars-title').textContent") == "Motor torques"
        body = {"robot": "coupled-4pcw", "state": {"steering": inp["steering"], "twist": inp["twist"]},
                "wrench": inp["wrench"], "backend": "clarabel"}
        ref = httpx.post(server.url + "/v1/allocate", json=body, timeout=60).json()
        np.testing.assert_allclose(tab.torques(), ref["torques"], atol=1e-7)
        np.testing.assert_allclose(tab.js("window.pcwUi.primary.answer.joint_torques"), ref["joint_torques"],
                                   atol=1e-7)
        tab.shot(shots, "ui-coupled.png")
        assert tab.errors == []
    finally:
        tab.close()
