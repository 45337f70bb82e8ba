"""What the page asks besides the stream (issue 31): the paper's baselines at a state (POST /v1/schemes),
the missions (GET /v1/missions[/name]), a URDF read into an inline description (POST /v1/robots/urdf),
and the page's own files (GET /ui). Checked against facts computed here: the minimum-norm solution's
normal equations, the power of Eq. 22 by hand, the energy optimum's bound, the floor's vertical balance."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
from apihelp import ROBOT

from allocator import allocate

REPO = Path(__file__).resolve().parents[2]
SIDE = {"motor": {"rolling_torque": 6.0, "steering_torque": 8.0},
        "energy": {"rolling_kappa_a": 3.39, "rolling_kappa_b": 2.31, "steering_kappa_a": 2.98, "steering_kappa_b": 1.4}}
STATE = {"steering": [0.1, 0.2, 0.3, 0.4], "twist": [0.5, 0.0, 0.1]}
WRENCH = [20.0, -10.0, 3.0]


def test_scheme1_is_the_minimum_norm_solution_and_costs_at_least_the_energy_optimum(client, robot):
    r = client.post("/v1/schemes", json={"robot": ROBOT, "items": [{"state": STATE, "wrench": WRENCH}]})
    assert r.status_code == 200, r.text
    s1 = r.json()["results"][0]["scheme1"]
    tau = np.array(s1["torques"])
    C = robot.constraint_matrix(STATE["steering"])
    # normal equations of min |tau|^2 s.t. C^T tau = F: tau = C lambda with C^T C lambda = F
    lam = np.linalg.solve(C.T @ C, np.array(WRENCH))
    np.testing.assert_allclose(tau, C @ lam, atol=1e-12)
    qd = C @ np.array(STATE["twist"])
    power = np.sum(robot.kappa_b * tau**2 + robot.kappa_a * np.abs(tau) + np.maximum(tau * qd, 0.0))
    assert s1["power"]["total"] == pytest.approx(power, rel=1e-12)
    assert s1["within_limits"] and s1["beyond_limits"] == [0] * 8
    best = allocate(robot, steering=STATE["steering"], wrench=WRENCH, twist=STATE["twist"], criterion="energy",
                    backend="clarabel", delta=0.0)
    assert best.power.total <= s1["power"]["total"] + 1e-6  # Scheme 1 is feasible here: the optimum costs no more
    s2 = r.json()["results"][0]["scheme2"]
    B = robot.lever  # Scheme 2 weighs tau_j / B_jj: tau = B^2 C (C^T B^2 C)^-1 F
    np.testing.assert_allclose(s2["torques"], B**2 * (C @ np.linalg.solve(C.T @ (B[:, None] ** 2 * C), WRENCH)),
                               atol=1e-12)


def test_schemes_flag_the_joints_beyond_their_limits(client):
    r = client.post("/v1/schemes", json={"robot": ROBOT, "items": [
        {"state": {"steering": [0, 0, 0, 0]}, "wrench": [1000.0, 0.0, 0.0]}]}).json()["results"][0]["scheme1"]
    assert r["beyond_limits"] == [1, 0, 1, 0, 1, 0, 1, 0] and not r["within_limits"]
    assert "power" not in r or r["power"] is None  # no joint velocities: no power


@pytest.mark.parametrize("item,field", [
    ({"state": {"steering": [0.1, 0.2, 0.3]}, "wrench": WRENCH}, "items[0].state.steering"),
    ({"state": {"steering": [0, 0, 0, 0], "joint_velocity": [1, 0]}, "wrench": WRENCH},
     "items[0].state.joint_velocity"),
    ({"state": {"steering": [0, 0, 0, 0], "twist": [1, 0, 0], "joint_velocity": [0] * 8}, "wrench": WRENCH},
     "items[0].state"),
    ({"state": {"steering": [0, 0, 0, 0]}, "wrench": [1, 2]}, "items[0].wrench"),
])
def test_schemes_errors_name_the_field(client, item, field):
    r = client.post("/v1/schemes", json={"robot": ROBOT, "items": [item]})
    assert r.status_code == 422, r.text
    assert r.json()["field"] == field


def test_missions_and_their_states(client, robot):
    names = [m["name"] for m in client.get("/v1/missions").json()["missions"]]
    assert names == ["paper", "dash"]
    d = client.get("/v1/missions/dash").json()
    assert d["steps"] == len(d["time"]) == 71 and d["step"] == 0.02
    N = np.array(d["normal_forces"])
    mass = 52.0 + 4 * 5.0
    np.testing.assert_allclose(N.sum(axis=1), mass * 9.81, rtol=1e-9)  # the floor carries the weight
    assert (N == 0).any(axis=1)[[0, -1]].all()  # a wheel lifts at launch and at the stop (docs/traction.md)
    k = 30  # the wrench the PCWs must apply, from the model's own dynamics at that state
    F = robot.required_wrench(d["steering"][k], d["twist"][k], _analytic_rate(d, k))
    np.testing.assert_allclose(d["wrench"][k], F, rtol=1e-6, atol=1e-6)
    assert client.get("/v1/missions/nope").status_code == 404


def _analytic_rate(d: dict, k: int) -> np.ndarray:
    """d/dt of the platform-frame twist at step k, from the dash's analytic derivatives."""
    from allocator.missions import MISSIONS
    from allocator.trajectory import platform_acceleration

    tr = MISSIONS["dash"].trajectory
    t = d["time"][k]
    return platform_acceleration(tr.pose(t), tr.velocity(t), tr.acceleration(t))


def test_a_urdf_is_read_into_the_preset_it_describes(client, robot):
    side = tomllib.loads((REPO / "docs/paper-4pcw.urdf.toml").read_text())
    r = client.post("/v1/robots/urdf", json={"urdf": (REPO / "docs/paper-4pcw.urdf").read_text(), "options": side})
    assert r.status_code == 200, r.text
    desc = r.json()["robot"]
    np.testing.assert_allclose([[w["x"], w["y"], w["radius"], w["offset"]] for w in desc["wheels"]],
                               np.column_stack([robot.x, robot.y, robot.radius, robot.offset]), atol=1e-9)
    a = client.post("/v1/allocate", json={"robot": desc, "state": STATE, "wrench": WRENCH, "backend": "clarabel"})
    assert a.status_code == 200, a.text


@pytest.mark.parametrize("body,field", [
    ({"urdf": "<robot name='x'><link name='a'>", "options": SIDE}, "urdf"),
    ({"urdf": "not xml at all", "options": SIDE}, "urdf"),
    ({"urdf": "__URDF__", "options": {"energy": {}}}, "options.motor"),
    ({"urdf": "__URDF__", "options": {"motor": {"rolling_torque": -1, "steering_torque": 8}, "energy": {}}},
     "options.motor.rolling_torque"),
    ({"urdf": "__URDF__", "options": {"bogus": 1, "motor": {}, "energy": {}}}, "options.bogus"),
    ({"urdf": ""}, "urdf"),
])
def test_a_bad_urdf_is_a_422_naming_the_field(client, body, field):
    if body["urdf"] == "__URDF__":
        body = {**body, "urdf": (REPO / "docs/paper-4pcw.urdf").read_text()}
    r = client.post("/v1/robots/urdf", json=body)
    assert r.status_code == 422, r.text
    assert r.json()["field"] == field, r.json()
    assert "/tmp" not in r.json()["message"]  # the server's temporary file is not shown


def test_the_page_is_served_offline_with_a_strict_policy(client):
    r = client.get("/ui")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    csp = r.headers["content-security-policy"]
    assert "default-src 'none'" in csp and "script-src 'self'" in csp and "connect-src 'self'" in csp
    files = {"index.html": r.text}
    for name in sorted(p.name for p in (REPO / "api/ui").iterdir()):
        if name != "index.html":
            a = client.get("/ui/" + name)
            assert a.status_code == 200, name
            files[name] = a.text
    for name, text in files.items():  # every reference is to the page's own files: nothing from elsewhere
        refs = re.findall(r"""(?:src|href)=["']([^"']+)["']|^import\b[^;]*?from\s+["']([^"']+)["']""", text, re.M)
        refs += [("", x) for x in re.findall(r"url\(([^)]+)\)", text)] if name.endswith(".css") else []
        for ref in (x for group in refs for x in group if x):
            assert ref.startswith(("/ui/", "./", "data:")), (name, ref)
        assert not re.search(r"https?://(?!www\.w3\.org/2000/svg)", text), name
    for bad in ("/ui/nope.js", "/ui/..%2Fapp.py", "/ui/ui.py", "/ui/.hidden.js"):
        assert client.get(bad).status_code in (404, 422), bad
