"""The stream's optional `baselines` (issue 31: the page's Scheme 1 without a request of its own): each
step's answer carries the paper's baselines at the step's state when the configuration asks for them, and
only then (a client that does not ask sees /v1/allocate's answer, unchanged).

Independent facts: Scheme 1 is the least-norm solution of C^T tau = F (Eq. 28), here numpy's normal
equations on the robot's C; Scheme 2 weights it by the contact scaling B (Eq. 29), here B^2 C (C^T B^2 C)^-1 F;
the power is the exact [tau qdot]+ + kappa_a |tau| + kappa_b tau^2 summed here; and the answer must be the one
POST /v1/schemes gives at the same state."""

from __future__ import annotations

import httpx
import numpy as np
import pytest
from apihelp import ROBOT

from allocator.schemes import contact_scaling
from api.client import StreamClient, StreamError

STATE = {"steering": [0.1, 0.2, 0.3, 0.4], "joint_velocity": [1.0, 0.0, 1.0, 0.5, 1.0, 0.0, 1.0, -0.5]}
WRENCHES = [[20.0, -10.0, 3.0], [900.0, 0.0, 0.0]]  # the second beyond the limits: Scheme 1 ignores them


def exact_power(robot, tau, qd) -> float:
    return float(np.sum(np.maximum(tau * qd, 0.0) + robot.kappa_a * np.abs(tau) + robot.kappa_b * tau * tau))


def test_baselines_ride_in_every_answer_and_equal_the_schemes_endpoint(server, robot):
    C = robot.constraint_matrix(STATE["steering"])
    B = np.diag(np.asarray(contact_scaling(robot), dtype=float))
    qd = np.asarray(STATE["joint_velocity"])
    with StreamClient(server.url, robot=ROBOT, criterion="energy", backend="osqp",
                      baselines=["scheme1", "scheme2"]) as s:
        for F in WRENCHES:
            a = s.step(STATE, F)
            body = {"robot": ROBOT, "items": [{"state": STATE, "wrench": F}]}
            ref = httpx.post(server.url + "/v1/schemes", json=body, timeout=30).json()["results"][0]
            assert a["baselines"] == ref
            tau1 = np.asarray(a["baselines"]["scheme1"]["torques"])
            np.testing.assert_allclose(tau1, C @ np.linalg.solve(C.T @ C, F), atol=1e-9)
            tau2 = np.asarray(a["baselines"]["scheme2"]["torques"])
            np.testing.assert_allclose(tau2, B @ B @ C @ np.linalg.solve(C.T @ B @ B @ C, F), atol=1e-9)
            assert a["baselines"]["scheme1"]["power"]["total"] == pytest.approx(exact_power(robot, tau1, qd), rel=1e-9)
            assert a["torques"] != a["baselines"]["scheme1"]["torques"]  # the allocator's own answer beside it
        assert a["status"] == "saturated" and a["baselines"]["scheme1"]["within_limits"] is False


def test_without_baselines_the_answer_is_the_allocate_response_alone(server):
    with StreamClient(server.url, robot=ROBOT, criterion="energy", backend="clarabel") as s:
        a = s.step(STATE, WRENCHES[0])
    ref = httpx.post(server.url + "/v1/allocate", json={"robot": ROBOT, "criterion": "energy", "backend": "clarabel",
                                                         "state": STATE, "wrench": WRENCHES[0]}, timeout=30).json()
    assert "baselines" not in a and set(a) - {"id"} == set(ref)


def test_only_the_asked_baselines_and_a_refused_step_is_an_error_frame(server):
    with StreamClient(server.url, robot=ROBOT, baselines=["scheme1"]) as s:
        a = s.step(STATE, WRENCHES[0])
        assert set(a["baselines"]) == {"scheme1"}
        with pytest.raises(StreamError) as err:  # a state the robot refuses: the step's error frame, no baselines
            s.step({"steering": [0.1, 0.2, 0.3]}, WRENCHES[0])
        assert err.value.field == "state.steering"
        assert set(s.step(STATE, WRENCHES[0])["baselines"]) == {"scheme1"}  # the stream goes on
