"""POST /v1/allocate/batch with `independent: true` (docs/api.md; docs/spec.md section 9's independent states) on a
real uvicorn server: each result is what /v1/allocate answers for that item alone, and the torques meet the
wrench through Eq. 4's C computed here; a backend with a batch solver (dual) solves the items by
Allocator.step_batch, the others item by item from a fresh start."""

from __future__ import annotations

import numpy as np
import pytest
from apihelp import ROBOT

RNG = np.random.default_rng(29)


def _items(count: int, kind: str = "joint_velocity", beyond_every: int = 5) -> list[dict]:
    items = []
    for k in range(count):
        state: dict = {"steering": RNG.uniform(-np.pi, np.pi, 4).tolist()}
        if kind == "joint_velocity":
            state["joint_velocity"] = RNG.normal(0, 2, 8).tolist()
        elif kind == "twist":
            state["twist"] = RNG.normal(0, 0.4, 3).tolist()
        wrench = (RNG.normal(size=3) * [30, 30, 8]) * (40 if k % beyond_every == 0 else 1)
        items.append({"state": state, "wrench": wrench.tolist()})
    return items


def _assert_each_is_the_single_answer(client, robot, body: dict, results: list[dict], atol: float = 1e-7) -> None:
    common = {k: v for k, v in body.items() if k not in ("items", "independent")}
    assert len(results) == len(body["items"])
    for item, res in zip(body["items"], results):
        one = client.post("/v1/allocate", json={**common, **item})
        assert one.status_code == 200, one.text
        one = one.json()
        assert res["status"] == one["status"]
        assert res["certified"] == one["certified"]  # a batch row is certified as the step is
        np.testing.assert_allclose(res["torques"], one["torques"], rtol=0, atol=atol)
        assert res["objective"] == pytest.approx(one["objective"], rel=1e-7, abs=1e-7)
        assert res["joint_saturation"] == one["joint_saturation"]
        for side in ("lower", "upper"):
            np.testing.assert_allclose(res["limits"][side], one["limits"][side], rtol=1e-12)
        if "power" in one:
            for key in ("output", "loss", "total"):
                assert res["power"][key] == pytest.approx(one["power"][key], rel=1e-6, abs=1e-6)
        else:
            assert "power" not in res
        for key in ("joint_torques", "unallocated_wrench"):
            assert (key in res) == (key in one)
            if key in one:
                np.testing.assert_allclose(res[key], one[key], rtol=0, atol=1e-6)
        if res["status"] == "optimal" and "joint_torques" not in res:  # the statics, with Eq. 4's C
            C = robot.constraint_matrix(item["state"]["steering"])
            np.testing.assert_allclose(C.T @ np.array(res["torques"]), item["wrench"], atol=1e-6)


@pytest.mark.parametrize("kind", ["joint_velocity", "twist", "none"])
def test_independent_items_on_the_batch_solver_are_the_single_answers(client, robot, kind):
    body = {"robot": ROBOT, "backend": "dual", "criterion": "energy", "independent": True,
            "items": _items(12, kind)}
    r = client.post("/v1/allocate/batch", json=body)
    assert r.status_code == 200, r.text
    out = r.json()
    assert {res["status"] for res in out["results"]} == {"optimal", "saturated"}
    assert all("optimality" not in res for res in out["results"])  # batch rows: no KKT measure
    assert all(res["certified"] == ("optimality_gap" in res) == (res["status"] == "optimal") for res in out["results"])
    _assert_each_is_the_single_answer(client, robot, body, out["results"])


def test_independent_items_do_not_depend_on_each_other(client):
    """Reversing the items reverses the results, torque for torque (no warm start chains them)."""
    items = _items(8)
    body = {"robot": ROBOT, "backend": "dual", "independent": True, "items": items}
    forward = client.post("/v1/allocate/batch", json=body).json()["results"]
    backward = client.post("/v1/allocate/batch", json={**body, "items": items[::-1]}).json()["results"]
    for a, b in zip(forward, backward[::-1]):
        np.testing.assert_allclose(a["torques"], b["torques"], rtol=0, atol=1e-9)


def test_items_the_arrays_cannot_take_and_other_backends_go_item_by_item(client, robot):
    """Mixed velocities, an acceleration, a limits override, or a backend without a batch solver: each item
    from a fresh start, full /v1/allocate responses (the optimality measure included)."""
    items = _items(3, "twist") + _items(3, "none")
    items[1]["state"]["acceleration"] = [0.5, 0.0, 0.1]
    for extra in ({"backend": "dual"}, {"backend": "osqp"},
                  {"backend": "dual", "limits": {"lower": [-3.0] * 8, "upper": [3.0] * 8}}):
        body = {"robot": ROBOT, "independent": True, "items": items, **extra}
        r = client.post("/v1/allocate/batch", json=body)
        assert r.status_code == 200, r.text
        results = r.json()["results"]
        assert all("optimality" in res for res in results)
        _assert_each_is_the_single_answer(client, robot, body, results)


def test_a_transmission_robots_rows_carry_the_joint_torques(client):
    """coupled-4pcw: the motor torques and joint_torques G^T tau_m of every row, as /v1/allocate gives them."""
    from allocator import load_robot

    robot = load_robot("coupled-4pcw")
    body = {"robot": "coupled-4pcw", "backend": "dual", "independent": True, "items": _items(6)}
    r = client.post("/v1/allocate/batch", json=body)
    assert r.status_code == 200, r.text
    results = r.json()["results"]
    assert all("joint_torques" in res for res in results)
    _assert_each_is_the_single_answer(client, robot, body, results)
    for item, res in zip(body["items"], results):  # the joints' statics with Eq. 4's C (no G)
        if res["status"] == "optimal":
            C = robot.constraint_matrix(item["state"]["steering"])
            np.testing.assert_allclose(C.T @ np.array(res["joint_torques"]), item["wrench"], atol=1e-6)


def test_bad_independent_batches_are_422s_naming_the_field(client):
    items = _items(4)
    r = client.post("/v1/allocate/batch", json={"robot": ROBOT, "backend": "dual", "independent": True,
                                                "items": items, "warm_start": [0.0] * 8})
    assert r.status_code == 422 and r.json()["field"] == "warm_start", r.text
    bad = [dict(it) for it in items]
    bad[2] = {"state": {"steering": [0.0, 0.1, 0.2]}, "wrench": [1.0, 0.0, 0.0]}
    r = client.post("/v1/allocate/batch", json={"robot": ROBOT, "backend": "dual", "independent": True,
                                                "items": bad})
    assert r.status_code == 422 and r.json()["field"] == "items[2].state.steering" and r.json()["item"] == 2, r.text
    r = client.post("/v1/allocate/batch", json={"robot": ROBOT, "independent": "yes", "items": items})
    assert r.status_code == 422 and "independent" in r.json()["field"], r.text
