"""Helpers of the HTTP tests: the registry at test time, the in-process reference, the limit check."""

from __future__ import annotations

import numpy as np

from allocator import allocate, backend_specs

ROBOT = "paper-4pcw"
TOKEN = "s3cret-token"  # PCW_TOKEN of the auth server
AUTH_MAX_BODY = 20_000  # its PCW_MAX_BODY_BYTES
AUTH_MAX_BATCH = 5  # its PCW_MAX_BATCH
STREAM_MAX_FRAME = 4096  # PCW_STREAM_MAX_FRAME_BYTES of the stream server
STREAM_MAX_IN_FLIGHT = 4  # its PCW_STREAM_MAX_IN_FLIGHT


def installed_backends() -> list[str]:
    """The installed backends, from the registry, at test time (what the tests iterate over)."""
    from allocator.backends import backend_installed

    return sorted(n for n, s in backend_specs(include_missing=True).items() if backend_installed(s))


def criteria_of(backend: str) -> list[str]:
    return sorted(backend_specs(include_missing=True)[backend].criteria)


def exact(backend: str) -> bool:
    return backend_specs(include_missing=True)[backend].exact


def reference(robot, body: dict):
    """allocate() in this process on the same input as an /v1/allocate body."""
    st = body["state"]
    limits = body.get("limits")
    return allocate(robot, steering=st["steering"], wrench=body["wrench"],
                    joint_velocity=st.get("joint_velocity"), twist=st.get("twist"),
                    criterion=body.get("criterion", "energy"), backend=body["backend"],
                    limits=None if limits is None else (limits["lower"], limits["upper"]),
                    warm_start=body.get("warm_start"), **body.get("options", {}))


def expected_limits(robot, body: dict):
    """The limits the torques must respect, computed here (not taken from the response)."""
    if body.get("limits"):
        return np.array(body["limits"]["lower"]), np.array(body["limits"]["upper"])
    st = body["state"]
    qd = st.get("joint_velocity")
    if qd is None and st.get("twist") is not None:
        qd = robot.joint_velocity(st["steering"], st["twist"])
    return robot.torque_limits(qd)


def assert_within_limits(robot, body: dict, result: dict):
    lo, up = expected_limits(robot, body)
    tau = np.array(result["torques"], dtype=float)
    assert tau.shape == lo.shape, result
    assert np.all(np.isfinite(tau)), result
    assert np.all(tau >= lo) and np.all(tau <= up), (tau, lo, up)
    assert result["limits"]["lower"] == lo.tolist() and result["limits"]["upper"] == up.tolist()


def assert_matches(result: dict, ref, *, atol: float) -> None:
    """A service result equals an in-process AllocationResult (torques to atol, same status and names)."""
    assert result["status"] == ref.status, (result, ref)
    assert result["criterion"] == ref.criterion and result["backend"] == ref.backend
    np.testing.assert_allclose(result["torques"], ref.torques, rtol=0, atol=atol)
    assert np.isclose(result["wrench_residual"], ref.wrench_residual, rtol=1e-6, atol=max(atol, 1e-9))
    if np.isfinite(ref.objective):
        assert result["objective"] is not None
        assert np.isclose(result["objective"], ref.objective, rtol=1e-8, atol=atol)
    else:
        assert result["objective"] is None
    if ref.status == "saturated":
        np.testing.assert_allclose(result["unallocated_wrench"], ref.unallocated_wrench, rtol=0,
                                   atol=max(atol, 1e-6) * 100)
    else:
        assert "unallocated_wrench" not in result
    if ref.power is None:
        assert "power" not in result
    else:
        for k in ("output", "loss", "total"):
            assert np.isclose(result["power"][k], getattr(ref.power, k), rtol=1e-8, atol=atol)
    assert result["iterations"] is None or isinstance(result["iterations"], int)
