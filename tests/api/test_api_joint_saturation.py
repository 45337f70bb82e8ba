"""`joint_saturation` in the JSON of /v1/allocate and /v1/allocate/batch (docs/spec.md section 8), against the
hand-derived cases of tests/allocator/test_joint_saturation.py: paper-4pcw with every steering angle 0
produces f_x with its rolling joints alone, at most 423.8 N in all; f_x = +-1000 N holds every rolling joint
at its upper (lower) limit, f_x = 300 N leaves every joint inside."""

from __future__ import annotations

from apihelp import ROBOT

ZERO = {"steering": [0.0, 0.0, 0.0, 0.0]}


def test_allocate_flags_the_saturated_joints(client):
    for fx, flags in ((1000.0, [1, 0] * 4), (-1000.0, [-1, 0] * 4), (300.0, [0] * 8)):
        r = client.post("/v1/allocate", json={"robot": ROBOT, "state": ZERO, "wrench": [fx, 0.0, 0.0],
                                              "backend": "osqp"})
        assert r.status_code == 200, r.text
        assert r.json()["joint_saturation"] == flags


def test_batch_flags_every_item(client):
    items = [{"state": ZERO, "wrench": [fx, 0.0, 0.0]} for fx in (1000.0, 300.0, -1000.0)]
    r = client.post("/v1/allocate/batch", json={"robot": ROBOT, "backend": "clarabel", "items": items})
    assert r.status_code == 200, r.text
    assert [x["joint_saturation"] for x in r.json()["results"]] == [[1, 0] * 4, [0] * 8, [-1, 0] * 4]


def test_flags_follow_a_limits_override(client, robot):
    lo, up = robot.torque_limits()
    up = up.copy()
    up[0] = 1.0
    r = client.post("/v1/allocate", json={"robot": ROBOT, "state": ZERO, "wrench": [300.0, 0.0, 0.0],
                                          "limits": {"lower": lo.tolist(), "upper": up.tolist()}})
    assert r.status_code == 200, r.text
    assert r.json()["joint_saturation"][0] == 1
