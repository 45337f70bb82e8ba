"""The service's page (GET /ui, issue 31) in a real browser: Debian's Chromium, headless, driven by
playwright against real uvicorn servers. What a user sees is checked against the service's own answers
(/v1/allocate for the same input) and against computations made here (Scheme 1's normal equations, the
mission's energy by the library's trapezoidal integral of chained in-process steps).

Screenshots go to a temporary folder, or to $PCW_UI_SCREENSHOTS (docs/ui.md's are made with
PCW_UI_SCREENSHOTS=docs/figures/ui)."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from apihelp import TOKEN

from allocator import Allocator, load_robot
from allocator.energy import trajectory_energy

# the browser: the shared `browser` fixture (tests/conftest.py, tests/browserhelp.py: Debian's chromium through
# playwright's executable_path, headless; a failure in CI when it is missing)


@pytest.fixture(scope="module")
def shots(tmp_path_factory):
    out = Path(os.environ.get("PCW_UI_SCREENSHOTS") or tmp_path_factory.mktemp("ui-shots"))
    out.mkdir(parents=True, exist_ok=True)
    return out


class Page:
    """A tab on the page with its console's errors collected."""

    def __init__(self, browser, url: str) -> None:
        self.url = url
        self.page = browser.new_page(viewport={"width": 1400, "height": 1000})
        self.errors: list[str] = []
        self.page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        self.page.on("pageerror", lambda e: self.errors.append(f"page error: {e}"))

    def js(self, expr: str):
        return self.page.evaluate(expr)

    def wait(self, expr: str, timeout: float = 30.0):
        """Polls a JavaScript expression until it is truthy (the page's CSP forbids playwright's own
        wait_for_function, which evaluates a string)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            value = self.page.evaluate(expr)
            if value:
                return value
            time.sleep(0.05)
        raise AssertionError(f"timed out waiting for {expr}; console errors: {self.errors}")

    def settled(self):
        """Waits until the answer shown is the answer to the current input, and returns the input."""
        self.wait("!window.pcwUi.configuring && window.pcwUi.primary.answer && !window.pcwUi.busy && "
                  "!window.pcwUi.dirty && window.pcwUi.since === null")
        return self.js("({wrench: window.pcwUi.wrench, steering: window.pcwUi.steering, twist: window.pcwUi.twist})")

    def torques(self) -> list[float]:
        return self.js("[...document.querySelectorAll('#bars .val')].map(e => Number(e.dataset.torque))")

    def flags(self) -> list[int]:
        return self.js("[...document.querySelectorAll('#bars .val')].map(e => Number(e.dataset.saturation))")

    def choose(self, select: str, value: str) -> None:
        self.page.select_option(select, value)

    def shot(self, folder: Path, name: str) -> None:
        self.page.screenshot(path=str(folder / name), full_page=True)

    def close(self) -> None:
        self.page.close()


@pytest.fixture
def tab(browser, server):
    t = Page(browser, server.url)
    t.page.goto(server.url + "/ui")
    t.wait("document.querySelectorAll('#bars .val').length === 8")
    yield t
    t.close()


def allocate_like_the_page(server, inp: dict, backend: str, criterion: str = "energy") -> dict:
    body = {"robot": "paper-4pcw", "state": {"steering": inp["steering"], "twist": inp["twist"]},
            "wrench": inp["wrench"], "backend": backend, "criterion": criterion}
    r = httpx.post(server.url + "/v1/allocate", json=body, timeout=60)
    assert r.status_code == 200, r.text
    return r.json()


def test_page_loads_and_dragging_the_wrench_changes_torques_equal_to_allocate(tab, server, shots):
    tab.choose("#backend", "clarabel")  # an interior-point answer: the same with or without a warm start
    before = tab.settled()
    shown = tab.torques()
    ref = allocate_like_the_page(server, before, "clarabel")
    np.testing.assert_allclose(shown, ref["torques"], atol=1e-7)
    tab.shot(shots, "ui-interactive.png")
    handle = tab.page.locator("circle[data-drag=wrench]").bounding_box()
    x, y = handle["x"] + handle["width"] / 2, handle["y"] + handle["height"] / 2
    tab.page.mouse.move(x, y)
    tab.page.mouse.down()
    tab.page.mouse.move(x + 90, y - 60, steps=12)
    tab.page.mouse.up()
    after = tab.settled()
    assert after["wrench"][:2] != before["wrench"][:2]
    assert after["wrench"][0] > before["wrench"][0] and after["wrench"][1] > before["wrench"][1]  # right and up
    moved = tab.torques()
    assert np.abs(np.array(moved) - shown).max() > 1e-3
    np.testing.assert_allclose(moved, allocate_like_the_page(server, after, "clarabel")["torques"], atol=1e-7)
    # the compared allocator (feasible_zone / clarabel) and Scheme 1 on the same input
    cmp_shown = tab.js("window.pcwUi.compare.answer.torques")
    np.testing.assert_allclose(cmp_shown, allocate_like_the_page(server, after, "clarabel", "feasible_zone")["torques"],
                               atol=1e-6)
    robot = load_robot("paper-4pcw")
    C = robot.constraint_matrix(after["steering"])
    np.testing.assert_allclose(tab.js("window.pcwUi.scheme.torques"),
                               C @ np.linalg.solve(C.T @ C, after["wrench"]), atol=1e-9)
    # the m_z dial and a wheel's steering angle
    dial = tab.page.locator("circle[data-drag=dial]").bounding_box()
    tab.page.mouse.move(dial["x"] + dial["width"] / 2, dial["y"] + dial["height"] / 2)
    tab.page.mouse.down()
    tab.page.mouse.move(dial["x"] - 60, dial["y"] + 40, steps=8)
    tab.page.mouse.up()
    dialled = tab.settled()
    assert dialled["wrench"][2] != after["wrench"][2]
    wheel = tab.page.locator("rect[data-wheel='0']").bounding_box()
    tab.page.mouse.move(wheel["x"] + wheel["width"] / 2, wheel["y"] + wheel["height"] / 2)
    tab.page.mouse.down()
    tab.page.mouse.move(wheel["x"] + 40, wheel["y"] + 60, steps=8)
    tab.page.mouse.up()
    steered = tab.settled()
    assert steered["steering"][0] != dialled["steering"][0] and steered["steering"][1:] == dialled["steering"][1:]
    np.testing.assert_allclose(tab.torques(), allocate_like_the_page(server, steered, "clarabel")["torques"],
                               atol=1e-7)
    assert tab.js("window.pcwUi.latencies.length") >= 3
    assert tab.errors == []


def test_a_saturating_wrench_shows_the_flags(tab, server, shots):
    tab.page.fill("#fx", "1500")
    inp = tab.settled()
    assert inp["wrench"][0] == 1500
    ref = allocate_like_the_page(server, inp, tab.js("document.getElementById('backend').value"))
    assert ref["status"] == "saturated"
    assert tab.page.inner_text("[data-card=primary] .status") == "saturated"
    assert tab.flags() == ref["joint_saturation"] and any(ref["joint_saturation"])
    assert tab.page.locator("#bars .flag").count() == sum(1 for f in ref["joint_saturation"] if f)
    assert "unallocated" in tab.page.inner_text("[data-card=primary]")
    assert tab.page.inner_text("[data-card=scheme] .status") == "beyond limits"
    tab.shot(shots, "ui-saturated.png")
    assert tab.errors == []


def test_a_bad_robot_description_shows_the_fields_error_and_the_page_goes_on(tab, shots):
    tab.choose("#robot-select", "inline")
    desc = json.loads(tab.page.input_value("#robot-json"))
    desc["wheels"][1]["offset"] = 0.0
    tab.page.fill("#robot-json", json.dumps(desc))
    tab.page.click("#robot-apply")
    tab.wait("document.getElementById('robot-error').textContent.length > 0")
    assert tab.page.inner_text("#robot-error").startswith("robot.wheels[1].offset:")
    tab.settled()  # the page goes on with the last robot that worked
    assert len(tab.torques()) == 8 and tab.js("window.pcwUi.desc.wheels[1].offset") == 0.046
    tab.shot(shots, "ui-bad-robot.png")
    tab.page.fill("#robot-json", "{not json")
    tab.page.click("#robot-apply")
    tab.wait("document.getElementById('robot-error').textContent.startsWith('robot: not JSON')")
    tab.choose("#robot-select", "urdf")
    tab.page.fill("#urdf-text", "<robot name='x'><link name='a'></robot>")
    tab.page.click("#urdf-convert")
    tab.wait("document.getElementById('robot-error').dataset.field === 'urdf'")
    desc["wheels"][1]["offset"] = 0.03  # a valid inline robot: the page allocates for it
    tab.choose("#robot-select", "inline")
    tab.page.fill("#robot-json", json.dumps(desc))
    tab.page.click("#robot-apply")
    tab.settled()
    assert tab.page.inner_text("#robot-error") == ""
    tab.choose("#robot-select", "paper-4pcw")
    tab.settled()
    assert len(tab.torques()) == 8


@pytest.mark.slow  # ~10 s: the whole dash through two streams, then 71 chained steps solved again here
def test_the_dash_mission_plays_to_its_end_with_the_energy_of_chained_steps(tab, server, shots):
    tab.choose("#backend", "clarabel")
    tab.choose("#traction", "circle")
    tab.settled()
    tab.choose("#mission-select", "dash")
    tab.page.click("#mission-load")
    tab.wait("document.getElementById('mission-info').dataset.state === 'ready'", timeout=60)
    tab.choose("#mission-speed", "16")
    tab.page.click("#mission-play")
    tab.wait("document.getElementById('mission-info').dataset.state === 'ended'", timeout=60)
    steps = tab.js("window.pcwUi.mission.data.steps")
    assert tab.js("document.getElementById('mission-info').dataset.step") == str(steps - 1)
    shown = float(tab.js("document.querySelector('[data-track=primary]').dataset.energy"))
    d = httpx.get(server.url + "/v1/missions/dash", timeout=60).json()
    desc = dict(d["robot"], traction=dict(d["robot"]["traction"], model="circle", mu=0.6))
    alloc = Allocator(load_robot(desc), "energy", "clarabel")
    tau = [alloc.step(d["steering"][k], d["wrench"][k], joint_velocity=d["joint_velocity"][k],
                      acceleration=d["acceleration"][k]).torques for k in range(steps)]
    robot = load_robot(desc)
    e = trajectory_energy(np.array(d["time"]), np.array(tau), np.array(d["joint_velocity"]), robot.kappa_a,
                          robot.kappa_b).total
    assert shown == pytest.approx(e, rel=1e-6)
    # where Scheme 1 stays within the motors' limits and grips (so it was a candidate), it costs no less
    cheaper = tab.js("""(() => { const t = window.pcwUi.mission.tracks, bad = new Set(t.scheme.marks.map(m => m[0]));
        let n = 0, worse = 0; for (let k = 0; k < t.primary.done; k++) { if (bad.has(k)) continue; n++;
        if (t.primary.power[k] > t.scheme.power[k] + 1e-6) worse++; } return [n, worse]; })()""")
    assert cheaper[0] > 0 and cheaper[1] == 0, cheaper
    marks = tab.js("document.querySelectorAll('#timeline line.slip, #timeline line.limit, #timeline line.sat').length")
    assert marks > 0  # the dash's launch and stop load the casters to their grip (docs/traction.md)
    tab.shot(shots, "ui-mission-dash.png")
    tab.page.fill("#scrub", "10")
    tab.wait("document.getElementById('mission-info').dataset.step === '10'")
    tab.page.click("#mission-exit")
    tab.settled()


def test_with_a_token_the_page_asks_for_it_and_works_with_it(browser, auth_server, shots):
    t = Page(browser, auth_server.url)
    try:
        t.page.goto(auth_server.url + "/ui")
        t.wait("document.getElementById('token-dialog').open")
        t.page.fill("#token-input", "wrong")
        t.page.click("#token-submit")
        t.wait("document.getElementById('token-error').textContent.includes('refused')")
        t.shot(shots, "ui-token.png")
        t.page.fill("#token-input", TOKEN)
        t.page.click("#token-submit")
        t.wait("document.querySelectorAll('#bars .val').length === 8")
        t.settled()
        assert t.js("window.pcwUi.primary.ready") is True  # the stream opened with the token as its subprotocol
        assert t.js("sessionStorage.getItem('pcw-token')") == TOKEN
        assert TOKEN not in t.page.url
        t.page.fill("#fx", "60")
        assert t.settled()["wrench"][0] == 60
    finally:
        t.close()


def test_a_file_that_is_not_a_simulated_run_is_refused_by_name(tab, tmp_path):
    bad = tmp_path / "notes.json"
    bad.write_text(json.dumps({"hello": 1}))
    tab.page.set_input_files("#twin-file", str(bad))
    tab.wait("document.getElementById('twin-info').dataset.state === 'error'")
    assert tab.page.inner_text("#twin-info").startswith("notes.json: no energy.measured_j")
    assert tab.errors == []


@pytest.mark.slow
def test_the_physics_twins_run_is_shown_beside_the_models(tab, tmp_path, shots):
    """A real closed-loop run of the twin (MuJoCo, `pcw-allocator simulate`, the whole dash) loaded into the page:
    its summary (simulate.json), then step by step (simulate_run.json)."""
    import subprocess
    import sys

    pytest.importorskip("mujoco")
    out = tmp_path / "sim"
    subprocess.run([sys.executable, "-m", "studies.cli", "simulate", "--mission", "dash", "--backend", "clarabel",
                    "--no-animation", "--no-progress", "--out", str(out)], check=True,
                   cwd=Path(__file__).resolve().parents[2], capture_output=True, timeout=600)
    run = json.loads((out / "simulate.json").read_text())
    tab.choose("#backend", "clarabel")
    tab.choose("#traction", "circle")  # the dash's robot's traction, as the twin's
    tab.settled()
    tab.choose("#mission-select", "dash")
    tab.page.click("#mission-load")
    tab.wait("document.getElementById('mission-info').dataset.state === 'ready'", timeout=60)
    tab.page.set_input_files("#twin-file", str(out / "simulate.json"))
    tab.wait("document.getElementById('twin-info').dataset.state === 'loaded'")
    assert float(tab.js("document.getElementById('twin-info').dataset.measured")) == run["energy"]["measured_j"]
    row = tab.page.inner_text("[data-track=twin]")
    assert f"{run['energy']['measured_j']:.3f}" in row and "dash: clarabel / energy" in row
    # the page's energy beside it covers the run's duration: the whole dash
    model = float(tab.js("document.querySelector('[data-track=twin] [data-model]').dataset.model"))
    assert model == pytest.approx(tab.js("window.pcwUi.mission.tracks.primary.energy.at(-1)"))
    # the same run step by step (simulate_run.json beside it): the page shows tick 110 (t = 1.1 s) at step 55
    steps = json.loads((out / "simulate_run.json").read_text())
    ticks = steps["ticks"]
    assert steps["summary"] == run and len(ticks["time"]) == run["ticks"] >= 140  # the dash, and its hold
    tab.page.set_input_files("#twin-file", str(out / "simulate_run.json"))
    tab.wait("document.querySelector('#twin-info [data-steps]').dataset.steps === 'yes'")
    tab.page.fill("#scrub", "55")
    tab.wait("document.getElementById('mission-info').dataset.step === '55' && window.pcwUi.twinStep")
    assert tab.js("window.pcwUi.twinStep.tick") == 110 and ticks["time"][110] == pytest.approx(1.1)
    assert tab.js("window.pcwUi.twinStep.torques") == ticks["torques"][110]
    assert float(tab.page.get_attribute("[data-track=twin-steps]", "data-energy")) == ticks["energy"][110]
    # the twin's row of the time line: a mark at each step k for the ticks after step k - 1's up to step k's
    # that saturated, had a joint at a limit or a loaded wheel sliding, derived here from the file
    time = tab.js("window.pcwUi.mission.data.time")
    expected, j0 = set(), 0
    for k, tk in enumerate(time):
        j1 = max(j for j, t in enumerate(ticks["time"]) if t <= tk + 1e-9)
        for j in range(j0, j1 + 1):
            if ticks["status"][j] == "saturated":
                expected.add((round(k / (len(time) - 1) * 1000, 1), "sat"))
            elif any(ticks["joint_saturation"][j]):
                expected.add((round(k / (len(time) - 1) * 1000, 1), "limit"))
            if any(ticks["sliding"][j]):
                expected.add((round(k / (len(time) - 1) * 1000, 1), "slip"))
        j0 = j1 + 1
    assert {tuple(m) for m in twin_lane_marks(tab)} == expected
    # the file's power is the exact power of the tick's torques at its joint velocities (summed here), and the
    # ticks' energy is within 3 % of the energy MuJoCo's physics steps measured
    twin_robot = load_robot(steps["robot"])
    tau, qd = np.array(ticks["torques"][110]), np.array(ticks["joint_velocity"][110])
    p = np.sum(np.maximum(tau * qd, 0) + twin_robot.kappa_a * np.abs(tau) + twin_robot.kappa_b * tau ** 2)
    assert ticks["power"][110] == pytest.approx(p, rel=1e-4, abs=1e-4)
    total = ticks["energy"][-1] + ticks["power"][-1] * steps["control_period"]
    assert total == pytest.approx(run["energy"]["measured_j"], rel=0.03)
    tab.shot(shots, "ui-mission-twin.png")


def synthetic_run(mission: dict, seconds: float = 1.0, period: float = 0.01) -> dict:
    """A hand-made twin run of `mission` (the format of studies/twin_run.py), cut short at `seconds`: tick j's
    torques are j/100 on every joint, ticks 5-7 saturate, tick 30 has wheel 2 sliding, tick 50 a joint at its
    limit; the energy so far is j J and the power j W."""
    n = int(round(seconds / period))
    status = ["saturated" if 5 <= j <= 7 else "optimal" for j in range(n)]
    ticks = {"time": [j * period for j in range(n)], "pose": [[0.0, 0.0, 0.0]] * n,
             "torques": [[j / 100] * 8 for j in range(n)], "steering": [mission["steering"][0]] * n, "status": status,
             "joint_saturation": [[1 if j == 50 else 0] + [0] * 7 for j in range(n)],
             "energy": [float(j) for j in range(n)], "power": [float(j) for j in range(n)],
             "normal_force": [[44.0] * 4] * n, "utilisation": [[0.5] * 4] * n,
             "sliding": [[0, 1 if j == 30 else 0, 0, 0] for j in range(n)],
             "position_error_mm": [j / 10 for j in range(n)]}
    summary = {"mission": mission["name"], "backend": "clarabel", "criterion": "energy", "robot": "paper-4pcw-rigid",
               "duration_s": seconds, "ticks": n, "energy": {"measured_j": float(n), "predicted_j": None}}
    return {"format": "pcw-allocator twin run 1", "mission": mission["name"], "backend": "clarabel",
            "criterion": "energy", "control_period": period, "summary": summary, "ticks": ticks}


def twin_lane_marks(tab) -> list[tuple[float, str]]:
    """The time line's marks on its fourth row (the twin's): (x, kind)."""
    return tab.js("""[...document.querySelectorAll('#timeline line')].filter(l => l.getAttribute('y1') === '54.5')
        .map(l => [Number(l.getAttribute('x1')), l.getAttribute('class')])""")


def test_a_twin_run_plays_step_by_step_at_the_missions_steps(tab, server, tmp_path):
    mission = httpx.get(server.url + "/v1/missions/dash", timeout=60).json()
    path = tmp_path / "simulate_run.json"
    path.write_text(json.dumps(synthetic_run(mission)))
    tab.choose("#mission-select", "dash")
    tab.page.click("#mission-load")
    tab.wait("document.getElementById('mission-info').dataset.state === 'ready'", timeout=60)
    tab.page.set_input_files("#twin-file", str(path))
    tab.wait("document.querySelector('#twin-info [data-steps]') && "
             "document.querySelector('#twin-info [data-steps]').dataset.steps === 'yes'")
    # the summary's model energy beside the run's covers the run's 1.0 s only: step 50 (t = 1.0 s), hand-derived
    model = float(tab.js("document.querySelector('[data-track=twin] [data-model]').dataset.model"))
    assert model == tab.js("window.pcwUi.mission.tracks.primary.energy[50]")
    assert 0 < model < tab.js("window.pcwUi.mission.tracks.primary.energy.at(-1)")
    # step 10 is at t = 0.2 s: the twin's tick 20 (ticks every 10 ms), hand-derived
    tab.page.fill("#scrub", "10")
    tab.wait("document.getElementById('mission-info').dataset.step === '10'")
    row = tab.page.locator("[data-track=twin-steps]")
    assert row.get_attribute("data-tick") == "20" and float(row.get_attribute("data-energy")) == 20.0
    assert row.inner_text().split("\t")[-3:] == ["3", "0", "0"]  # ticks 5, 6, 7 saturated so far; no limit, no slip
    assert float(tab.page.get_attribute("[data-card=twin] [data-power]", "data-power")) == 20.0
    assert float(tab.page.get_attribute("[data-card=twin] [data-tracking]", "data-tracking")) == 2.0
    assert tab.js("window.pcwUi.twinStep.torques") == [0.2] * 8
    assert tab.page.locator("#bars .tick-twin").count() == 8
    assert tab.page.locator("#top .twin-force").count() == 4
    # the twin's row of the time line: saturated at steps 3 (ticks 5, 6) and 4 (tick 7), sliding at step 15
    # (tick 30), a joint at its limit at step 25 (tick 50); x = k / 70 * 1000, to a tenth of a pixel
    x = lambda k: round(k / 70 * 1000, 1)  # noqa: E731
    assert sorted(map(tuple, twin_lane_marks(tab))) == [(x(3), "sat"), (x(4), "sat"), (x(15), "slip"), (x(25), "limit")]
    # after the run's end (it was cut at 1.0 s) the row says so and the top view and bars show no twin
    tab.page.fill("#scrub", "60")
    tab.wait("document.getElementById('mission-info').dataset.step === '60'")
    assert "ended before this step" in tab.page.inner_text("[data-track=twin-steps]")
    assert tab.page.locator("[data-card=twin]").count() == 0 and tab.page.locator("#bars .tick-twin").count() == 0
    tab.page.click("#mission-exit")
    tab.settled()
    assert tab.page.locator("#top .twin-force").count() == 0
    assert tab.errors == []


def test_a_twin_run_file_without_its_ticks_is_refused_by_name(tab, server, tmp_path):
    run = synthetic_run(httpx.get(server.url + "/v1/missions/dash", timeout=60).json())
    del run["ticks"]["torques"]
    bad = tmp_path / "simulate_run.json"
    bad.write_text(json.dumps(run))
    tab.page.set_input_files("#twin-file", str(bad))
    tab.wait("document.getElementById('twin-info').dataset.state === 'error'")
    assert tab.page.inner_text("#twin-info") == "simulate_run.json: no ticks.torques: not a whole simulate_run.json"
    assert tab.errors == []
