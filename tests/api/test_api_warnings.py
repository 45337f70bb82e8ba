"""Implausible but valid robots get `warnings`, not an error (issue 28, item 5; docs/spec.md section 9), and
results carry the robot's joint names: over HTTP on a real server, in Python on the result."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from allocator import allocate, load_robot

BODY = {"state": {"steering": [0.1, 0.2, 0.3, 0.4]}, "wrench": [20.0, -10.0, 3.0], "backend": "clarabel",
        "criterion": "min_norm"}


def _robot(**changes) -> dict:
    d = copy.deepcopy(load_robot("paper-4pcw").description)
    for path, value in changes.items():
        where, key = path.rsplit(".", 1)
        obj = d
        for part in where.split("."):
            obj = obj[int(part)] if part.isdigit() else obj[part]
        obj[key] = value
    return d


@pytest.mark.parametrize("changes,field,value", [
    ({"wheels.0.radius": 60.0}, "wheels[0].radius", "60 m"),
    ({"wheels.2.offset": 0.5}, "wheels[2].offset", "0.5 m"),
    ({"platform.mass": 0.0004}, "platform.mass", "0.0004 kg"),
    ({"wheels.1.mass": 0.0002}, "wheels[1].mass", "0.0002 kg"),
])
def test_implausible_robot_is_answered_with_a_warning(client, changes, field, value):
    robot = _robot(**changes)
    r = client.post("/v1/allocate", json={**BODY, "robot": robot})
    assert r.status_code == 200, r.text
    body = r.json()
    hits = [w for w in body.get("warnings", []) if w.startswith(field + ":")]
    assert hits and value in hits[0], body.get("warnings")
    # the warning changes nothing: the answer is the in-process one of the same robot
    ref = allocate(robot, steering=BODY["state"]["steering"], wrench=BODY["wrench"], backend="clarabel",
                   criterion="min_norm")
    np.testing.assert_allclose(body["torques"], ref.torques, atol=1e-6)
    assert list(ref.warnings) == body["warnings"]


def test_plausible_robot_has_no_warnings(client):
    body = client.post("/v1/allocate", json={**BODY, "robot": "paper-4pcw"}).json()
    assert "warnings" not in body and "joint_names" not in body


def test_joint_names_come_back_in_joint_order(client):
    names = [f"j{k}_{kind}" for k in range(4) for kind in ("roll", "steer")]
    robot = {**_robot(), "joint_names": names}
    body = client.post("/v1/allocate", json={**BODY, "robot": robot}).json()
    assert body["joint_names"] == names and len(body["torques"]) == len(names)
    urdf = load_robot("docs/paper-4pcw.urdf")
    res = allocate(urdf, steering=BODY["state"]["steering"], wrench=BODY["wrench"], backend="clarabel")
    assert res.joint_names == urdf.joint_names and len(res.joint_names) == 8


@pytest.mark.parametrize("path,value,unit", [("wheels.0.offset", -0.06, "m"), ("platform.mass", -3.0, "kg"),
                                             ("wheels.1.radius", 0.0, "m")])
def test_validation_message_says_what_the_python_api_says(client, path, value, unit):
    """HTTP's 422 names the field, the bound with its unit and the value sent, as the Python API's error does."""
    from allocator.errors import AllocationInputError

    robot = _robot(**{path: value})
    r = client.post("/v1/allocate", json={**BODY, "robot": robot})
    assert r.status_code == 422, r.text
    field = path.replace(".0.", "[0].").replace(".1.", "[1].").replace("wheels.", "wheels")
    msg = r.json()["message"]
    assert msg.startswith(f"robot.{field}: must be ") and f" {unit}, got {value!r}" in msg, msg
    with pytest.raises(AllocationInputError) as exc:
        load_robot(robot)
    assert exc.value.field == field and "must be" in str(exc.value) and f"got {value:g}" in str(exc.value)
