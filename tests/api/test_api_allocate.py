"""POST /v1/allocate and /v1/allocate/batch on every installed backend equal in-process allocate()."""

from __future__ import annotations

import numpy as np
import pytest
from apihelp import ROBOT, assert_matches, assert_within_limits, criteria_of, exact, installed_backends, reference

STEER = [0.1, 0.2, 0.3, 0.4]
CASES = {
    # docs/spec.md section 6's example: joint velocities known (power reported)
    "joint_velocity": {"state": {"steering": STEER, "joint_velocity": [1, 0, 1, 0, 1, 0, 1, 0]},
                       "wrench": [20.0, -10.0, 3.0]},
    "twist": {"state": {"steering": [0.0, -0.5, 1.0, 2.5], "twist": [0.4, -0.2, 0.3]},
              "wrench": [-15.0, 25.0, -4.0]},
    "no_velocity": {"state": {"steering": [3.0, -2.0, 0.7, -0.1]}, "wrench": [5.0, 5.0, 1.0]},
    # beyond the limits: 200, saturated
    "saturated": {"state": {"steering": [0.0, 0.0, 0.0, 0.0]}, "wrench": [1000.0, 0.0, 0.0]},
}
ATOL = 1e-7  # N m: equal up to rounding (the solvers are deterministic; allocate() polishes every answer)


def test_backends_listing_matches_registry(client):
    body = client.get("/v1/backends").json()
    names = {b["name"]: b for b in body["backends"]}
    assert sorted(n for n, b in names.items() if b["installed"]) == installed_backends()
    for required in ("gpm", "osqp", "clarabel", "cvxpy"):
        assert required in names
    for name in installed_backends():
        assert names[name]["criteria"] == criteria_of(name)
        assert names[name]["exact"] == exact(name)
    assert client.get("/healthz").json()["backends"] == installed_backends()


@pytest.mark.parametrize("backend", installed_backends())
def test_allocate_equals_in_process(client, robot, backend):
    checked = 0
    for criterion in criteria_of(backend):
        for case_name, case in CASES.items():
            body = {"robot": ROBOT, **case, "criterion": criterion, "backend": backend}
            r = client.post("/v1/allocate", json=body)
            assert r.status_code == 200, (case_name, criterion, r.text)
            res = r.json()
            assert_within_limits(robot, body, res)
            assert_matches(res, reference(robot, body), atol=ATOL)
            assert (res["status"] == "saturated") == (case_name == "saturated")
            checked += 1
    if exact(backend):  # the exact (delta = 0) energy
        body = {"robot": ROBOT, **CASES["joint_velocity"], "criterion": "energy", "backend": backend,
                "options": {"delta": 0.0}}
        r = client.post("/v1/allocate", json=body)
        assert r.status_code == 200, r.text
        assert_within_limits(robot, body, r.json())
        assert_matches(r.json(), reference(robot, body), atol=ATOL)
    assert checked


def test_spec_example_response_fields(client, robot):
    backend = "osqp" if "osqp" in installed_backends() else installed_backends()[0]
    body = {"robot": ROBOT, **CASES["joint_velocity"], "criterion": "energy", "backend": backend}
    res = client.post("/v1/allocate", json=body).json()
    for key in ("torques", "status", "objective", "criterion", "backend", "iterations", "solve_time_ms",
                "wrench_residual", "power"):
        assert key in res
    assert res["status"] == "optimal" and "unallocated_wrench" not in res
    C = robot.constraint_matrix(STEER)
    assert np.max(np.abs(C.T @ np.array(res["torques"]) - body["wrench"])) <= 1e-6
    assert set(res["power"]) == {"output", "loss", "total"}
    assert np.isclose(res["power"]["total"], res["power"]["output"] + res["power"]["loss"])


def test_defaults_and_inline_robot(client, robot):
    """Criterion and backend default to the server's; an inline robot equals the preset it describes."""
    backend = installed_backends()[0]
    body = {"robot": ROBOT, **CASES["twist"], "backend": backend}
    res = client.post("/v1/allocate", json=body).json()
    assert res["criterion"] == "energy"
    inline = robot.to_description()
    inline.pop("limits")
    r2 = client.post("/v1/allocate", json={**body, "robot": inline})
    assert r2.status_code == 200, r2.text
    np.testing.assert_allclose(r2.json()["torques"], res["torques"], atol=ATOL)


def test_limits_override_and_warm_start(client, robot):
    lower = [-2.0, -1.0] * 4
    upper = [2.0, 1.5] * 4
    for backend in installed_backends():
        crit = "energy" if "energy" in criteria_of(backend) else criteria_of(backend)[0]
        body = {"robot": ROBOT, **CASES["joint_velocity"], "criterion": crit, "backend": backend,
                "limits": {"lower": lower, "upper": upper}}
        res = client.post("/v1/allocate", json=body).json()
        assert_within_limits(robot, body, res)
        assert_matches(res, reference(robot, body), atol=ATOL)
        warm = {**body, "warm_start": res["torques"]}
        res2 = client.post("/v1/allocate", json=warm).json()
        assert_within_limits(robot, warm, res2)
        assert_matches(res2, reference(robot, warm), atol=ATOL)


def _trajectory(k: int):
    """k slowly varying steps (steering, twist, wrench), the last one beyond the limits."""
    items = []
    for i in range(k):
        s = 0.05 * i
        items.append({"state": {"steering": [0.1 + s, 0.2 - s, 0.3 + 2 * s, 0.4],
                                "twist": [0.3 + 0.01 * i, -0.1, 0.2]},
                      "wrench": [20.0 - i, -10.0 + 0.5 * i, 3.0]})
    items.append({"state": {"steering": [0.0, 0.0, 0.0, 0.0], "joint_velocity": [1, 0, 1, 0, 1, 0, 1, 0]},
                  "wrench": [800.0, 10.0, 0.0]})
    items.append({"state": {"steering": [0.01, 0.0, 0.0, 0.0]}, "wrench": [10.0, 1.0, 0.5]})
    return items


@pytest.mark.parametrize("backend", installed_backends())
def test_batch_equals_chained_single_calls(client, robot, backend):
    crit = "energy" if "energy" in criteria_of(backend) else criteria_of(backend)[0]
    items = _trajectory(5)
    first_warm = None
    batch = {"robot": ROBOT, "criterion": crit, "backend": backend, "items": items}
    r = client.post("/v1/allocate/batch", json=batch)
    assert r.status_code == 200, r.text
    results = r.json()["results"]
    assert len(results) == len(items)
    previous = first_warm
    for item, res in zip(items, results):
        single = {"robot": ROBOT, **item, "criterion": crit, "backend": backend}
        if previous is not None:
            single["warm_start"] = previous
        one = client.post("/v1/allocate", json=single).json()
        assert_within_limits(robot, single, res)
        assert_matches(res, reference(robot, single), atol=ATOL)  # batch == in-process, chained
        np.testing.assert_allclose(res["torques"], one["torques"], rtol=0, atol=ATOL)  # batch == single
        assert res["status"] == one["status"]
        previous = res["torques"]
    assert results[-2]["status"] == "saturated"


def test_warm_start_outside_the_limits_is_harmless(client, robot):
    """A stale warm start far outside the limits still gives in-limit torques equal to allocate()'s."""
    for backend in installed_backends():
        crit = "energy" if "energy" in criteria_of(backend) else criteria_of(backend)[0]
        body = {"robot": ROBOT, **CASES["twist"], "criterion": crit, "backend": backend,
                "warm_start": [100.0, -100.0] * 4}
        r = client.post("/v1/allocate", json=body)
        assert r.status_code == 200, r.text
        assert_within_limits(robot, body, r.json())
        assert_matches(r.json(), reference(robot, body), atol=ATOL)


@pytest.mark.parametrize("backend", ["osqp", "clarabel", "newton"])
def test_failed_motors_and_saturation_modes_over_http(client, robot, backend):
    """docs/spec.md section 8 through the service: failed_joints (exact zeros), a stuck motor (lower == upper), lost
    directions when too few joints remain, preserve_direction (unallocated along F), as in process."""
    from allocator import allocate

    body = {"robot": ROBOT, **CASES["joint_velocity"], "backend": backend, "failed_joints": [0, 3]}
    r = client.post("/v1/allocate", json=body)
    assert r.status_code == 200, r.text
    out = r.json()
    ref = allocate(robot, STEER, [20.0, -10.0, 3.0], [1, 0, 1, 0, 1, 0, 1, 0], backend=backend, failed_joints=[0, 3])
    assert out["torques"][0] == 0.0 and out["torques"][3] == 0.0 and out["fixed_joints"] == [0, 3]
    assert np.allclose(out["torques"], ref.torques, atol=ATOL)
    lo, up = (list(v) for v in robot.torque_limits())
    lo[2] = up[2] = 1.5
    r = client.post("/v1/allocate", json={**body, "failed_joints": None, "limits": {"lower": lo, "upper": up}})
    assert r.status_code == 200 and r.json()["torques"][2] == 1.5
    r = client.post("/v1/allocate", json={**body, "failed_joints": [0, 1, 2, 3, 4, 5]}).json()
    assert r["status"] == "saturated" and len(r["lost_directions"]) == 1
    F = np.array([2000.0, -10.0, 3.0])
    r = client.post("/v1/allocate", json={"robot": ROBOT, "state": {"steering": STEER}, "wrench": F.tolist(),
                                          "backend": backend, "options": {"saturation": "preserve_direction"}})
    u = np.array(r.json()["unallocated_wrench"])
    assert np.linalg.norm(np.cross(u, F)) <= 1e-6 * np.linalg.norm(F) * np.linalg.norm(u)
    bad = client.post("/v1/allocate", json={**body, "failed_joints": [8]})
    assert bad.status_code == 422 and bad.json()["field"] == "failed_joints[0]"
