"""Transmissions through the HTTP service (issue 30), on the real uvicorn server: the presets' detail, inline
robots, /v1/allocate, the batch and the stream report the motor torques with `joint_torques` = G^T tau_m."""

from __future__ import annotations

import numpy as np
import pytest

from allocator import Allocator, load_robot
from api.client import StreamClient
from api.models import AllocateResponse
from api.service import dumps, to_response

STEERING = [0.1, 0.2, 0.3, 0.4]
TWIST = [0.4, -0.1, 0.3]
COUPLED_G = np.array([[12.0, 12.0], [0.0, 16.0]])  # coupled-4pcw's G, written out (coupling 1, 12:1, 16:1)


def _block(G2: np.ndarray, n: int = 4) -> np.ndarray:
    return np.kron(np.eye(n), G2)


def test_robot_detail_shows_the_transmission_and_the_motor_curves(client):
    body = client.get("/v1/robots/coupled-4pcw").json()
    assert body["wheels"][0]["transmission"] == {"kind": "coupled", "coupling": 1.0, "rolling_ratio": 12.0,
                                                 "steering_ratio": 16.0}
    assert body["motor"]["rolling_curve"] == {"voltage": 24.0, "torque_constant": 0.035,
                                              "back_emf_constant": 0.035, "resistance": 0.3}
    assert body["energy"]["rolling_kappa_b"] == pytest.approx(0.3 / 0.035**2)  # R / k_t^2 (Eq. M2)
    diff = client.get("/v1/robots/differential-4pcw").json()
    assert diff["wheels"][3]["transmission"]["kind"] == "differential"
    assert "transmission" not in client.get("/v1/robots/paper-4pcw").json()["wheels"][0]


def test_allocate_reports_motor_torques_and_joint_torques(client):
    r = client.post("/v1/allocate", json={"robot": "coupled-4pcw", "state": {"steering": STEERING, "twist": TWIST},
                                          "wrench": [20.0, -10.0, 3.0], "backend": "clarabel"})
    assert r.status_code == 200, r.text
    body = r.json()
    tau_m, tau = np.array(body["torques"]), np.array(body["joint_torques"])
    np.testing.assert_allclose(tau, _block(COUPLED_G).T @ tau_m, atol=1e-12)
    robot = load_robot("paper-4pcw")  # the joints' kinematics: C of the same geometry
    qd = robot.joint_velocity(STEERING, TWIST)
    assert tau @ qd == pytest.approx(np.dot([20.0, -10.0, 3.0], TWIST), abs=1e-6)  # power balance
    lo, up = np.array(body["limits"]["lower"]), np.array(body["limits"]["upper"])
    assert np.all(tau_m >= lo - 1e-9) and np.all(tau_m <= up + 1e-9)
    assert "joint_torques" not in client.post("/v1/allocate", json={
        "robot": "paper-4pcw", "state": {"steering": STEERING}, "wrench": [20.0, -10.0, 3.0]}).json()


def test_inline_robot_with_a_transmission_and_errors_naming_the_field(client):
    inline = load_robot("paper-4pcw").to_description()
    inline.pop("limits")
    for w in inline["wheels"]:
        w["transmission"] = {"kind": "geared", "rolling_ratio": 10.0, "steering_ratio": 10.0}
    inline["motor"] = {"rolling_torque": 0.6, "steering_torque": 0.8,
                       "steering_curve": {"stall_torque": 1.5, "no_load_speed": 400.0}}
    r = client.post("/v1/allocate", json={"robot": inline, "state": {"steering": STEERING}, "wrench": [20.0, 0, 0]})
    assert r.status_code == 200, r.text
    body = r.json()
    np.testing.assert_allclose(body["joint_torques"], 10.0 * np.array(body["torques"]), atol=1e-12)
    bad = [w.copy() for w in inline["wheels"]]
    bad[2] = dict(bad[2], transmission={"matrix": [[1.0, 2.0], [0.5, 1.0]]})
    r = client.post("/v1/allocate", json={"robot": dict(inline, wheels=bad), "state": {"steering": STEERING},
                                          "wrench": [20.0, 0, 0]})
    assert r.status_code == 422 and r.json()["field"] == "robot.wheels[2].transmission.matrix", r.text
    bad[2] = dict(bad[2], transmission={"kind": "coupled", "rolling_ratio": 3.0})
    r = client.post("/v1/allocate", json={"robot": dict(inline, wheels=bad), "state": {"steering": STEERING},
                                          "wrench": [20.0, 0, 0]})
    assert r.status_code == 422 and r.json()["field"] == "robot.wheels[2].transmission.coupling", r.text


def test_batch_and_stream_report_joint_torques(client, server):
    items = [{"state": {"steering": STEERING, "twist": TWIST}, "wrench": [20.0, -10.0, 3.0]},
             {"state": {"steering": [0.2, 0.3, 0.4, 0.5], "twist": TWIST}, "wrench": [10.0, 5.0, -1.0]}]
    r = client.post("/v1/allocate/batch", json={"robot": "differential-4pcw", "backend": "osqp", "items": items})
    assert r.status_code == 200, r.text
    ref = Allocator("differential-4pcw", backend="osqp")
    G = load_robot("differential-4pcw").transmission.block
    for res, item in zip(r.json()["results"], items):
        expect = ref.step(item["state"]["steering"], item["wrench"], twist=item["state"]["twist"])
        np.testing.assert_allclose(res["torques"], expect.torques, atol=1e-9)
        np.testing.assert_allclose(res["joint_torques"], G.T @ np.array(res["torques"]), atol=1e-12)
    with StreamClient(server.url, robot="coupled-4pcw", backend="osqp") as s:
        answers = [s.receive() for _ in [s.submit(it["state"], it["wrench"]) for it in items]]
    for a in answers:
        np.testing.assert_allclose(a["joint_torques"], _block(COUPLED_G).T @ np.array(a["torques"]), atol=1e-12)


def test_the_serialisation_of_a_transmission_result_is_the_response_models():
    result = Allocator("coupled-4pcw", "energy", "osqp").step(STEERING, [20.0, -10.0, 3.0], twist=TWIST)
    d = to_response(result, result.lower.tolist(), result.upper.tolist())
    assert dumps(d) == AllocateResponse(**d).model_dump_json(exclude_unset=True).encode()
