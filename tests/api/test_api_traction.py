"""Circle traction through the HTTP service (issue 15): inline robots, the state's acceleration, results."""

from __future__ import annotations

import copy

import numpy as np
from apihelp import ROBOT

from allocator import allocate, load_robot


def circle_inline(robot, mu=0.8, h=0.6):
    d = robot.to_description()
    d.pop("limits")
    d["traction"] = {k: v for k, v in d["traction"].items() if v is not None}
    d["traction"].update(model="circle", mu=mu)
    d["platform"] = dict(d["platform"], com_height=h)
    return d


def test_robot_detail_shows_the_traction_model(client):
    body = client.get(f"/v1/robots/{ROBOT}").json()
    assert body["traction"]["model"] == "box"
    assert body["platform"]["com_height"] == 0.0


def test_circle_robot_with_acceleration(client, robot):
    inline = circle_inline(robot)
    state = {"steering": [0.0] * 4, "acceleration": [-3.0, -2.0, 0.0]}
    for backend in ("clarabel", "osqp"):
        r = client.post("/v1/allocate", json={"robot": inline, "state": state, "wrench": [5.0, 3.0, 0.5],
                                              "backend": backend})
        assert r.status_code == 200, r.text
        res = r.json()
        ref = allocate(load_robot(copy.deepcopy(inline)), [0.0] * 4, [5.0, 3.0, 0.5], backend=backend,
                       acceleration=[-3.0, -2.0, 0.0])
        np.testing.assert_allclose(res["torques"], ref.torques, atol=1e-7)
        np.testing.assert_allclose(res["normal_forces"], ref.normal_forces)
        assert res["lifted_wheels"] == list(ref.lifted_wheels) and len(res["lifted_wheels"]) == 1
        assert res["traction_model"] == ("circle" if backend == "clarabel" else "polygon")
        assert res["traction_exact"] == (backend == "clarabel")
        assert max(res["contact_utilisation"]) <= 1 + 1e-9


def test_batch_and_errors(client, robot):
    inline = circle_inline(robot)
    items = [{"state": {"steering": [0.1] * 4, "acceleration": [1.0, 0.0, 0.0]}, "wrench": [20.0, 0.0, 0.0]},
             {"state": {"steering": [0.1] * 4}, "wrench": [20.0, 5.0, 0.0]}]
    r = client.post("/v1/allocate/batch", json={"robot": inline, "items": items, "backend": "clarabel"})
    assert r.status_code == 200, r.text
    assert all("normal_forces" in x for x in r.json()["results"])
    # gpm solves circles exactly (the null-space interior path): labelled like the cones
    r = client.post("/v1/allocate", json={"robot": inline, **items[0], "backend": "gpm"})
    assert r.status_code == 200, r.text
    assert r.json()["traction_model"] == "circle" and r.json()["traction_exact"] is True
    # a tipping acceleration: a 422 naming state.acceleration
    r = client.post("/v1/allocate", json={"robot": inline, "state": {"steering": [0.0] * 4,
                                          "acceleration": [-40.0, 0.0, 0.0]}, "wrench": [1.0, 0.0, 0.0],
                                          "backend": "clarabel"})
    assert r.status_code == 422 and r.json()["field"] == "state.acceleration", r.text
    # mu is required with circle
    bad = circle_inline(robot)
    del bad["traction"]["mu"]
    r = client.post("/v1/allocate", json={"robot": bad, **items[0], "backend": "clarabel"})
    assert r.status_code == 422 and r.json()["field"] == "robot.traction.mu", r.text
    # box responses carry no traction fields
    r = client.post("/v1/allocate", json={"robot": ROBOT, **items[1], "backend": "clarabel"})
    assert r.json().get("normal_forces") is None
