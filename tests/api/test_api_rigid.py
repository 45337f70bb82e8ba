"""Rigid-body dynamics over HTTP (docs/spec.md section 9): the robot description's `dynamics` and `bodies`, inline and
in GET /v1/robots/{name}; errors in tests/api/test_api_errors.py."""

from __future__ import annotations

import numpy as np
from test_api_errors import RIGID

from allocator import allocate, load_robot


def test_preset_detail_carries_dynamics_and_bodies(client):
    body = client.get("/v1/robots/paper-4pcw-rigid").json()
    assert body["dynamics"] == "rigid"
    assert body["wheels"][0]["bodies"] == {"caster": {"mass": 3.4, "com": [0.0, 0.0], "yaw_inertia": 0.0056144},
                                           "wheel": {"mass": 1.6, "axle_inertia": 0.002, "yaw_inertia": 0.001},
                                           "rotor": {"rolling": 0.0, "steering": 0.0}}
    paper = client.get("/v1/robots/paper-4pcw").json()
    assert paper["dynamics"] == "paper" and "bodies" not in paper["wheels"][0]


def test_inline_rigid_robot_allocates_as_the_library(client):
    state = {"steering": [0.1, 0.2, 0.3, 0.4]}
    r = client.post("/v1/allocate", json={"robot": RIGID, "state": state, "wrench": [20.0, -10.0, 3.0],
                                          "criterion": "energy", "backend": "clarabel"})
    assert r.status_code == 200, r.text
    robot = load_robot(RIGID)
    assert robot.dynamics == "rigid"
    ref = allocate(robot, state["steering"], [20.0, -10.0, 3.0], criterion="energy", backend="clarabel")
    np.testing.assert_allclose(r.json()["torques"], ref.torques, atol=1e-6)
