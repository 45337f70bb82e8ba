"""WebSocket /v1/stream (docs/spec.md section 8) on real uvicorn servers, with a real WebSocket client (`websockets`,
raw for the protocol's edges, and the project's `api.client.StreamClient`).

Independent facts used: the same steps chained through an in-process `Allocator` (the stream's answers
must be those, in order), a fresh Allocator's first step (iterations of a warm-started gpm must fall
below it), the close codes of RFC 6455 (1007 invalid data, 1008 policy, 1009 too big), and wall-clock
time for the slow backend (a time-limited gpm spends its whole time limit per step).
"""

from __future__ import annotations

import json
import threading
import time

import httpx
import numpy as np
import pytest
from apihelp import ROBOT, STREAM_MAX_FRAME, STREAM_MAX_IN_FLIGHT, TOKEN
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from allocator import Allocator
from allocator.trajectory import trajectory_states
from api.client import StreamClient, StreamClosed, StreamError, stream_url

STATE = {"steering": [0.1, 0.2, 0.3, 0.4], "joint_velocity": [1, 0, 1, 0, 1, 0, 1, 0]}
WRENCH = [20.0, -10.0, 3.0]
SLOW_TIME = 0.3  # s per step of the slow configuration, at most
# gpm from all-ones with a tolerance it never meets: the paper's plain method works each step until its time
# limit or until its steps stall at floating-point resolution (~800 iterations, ~50 ms here)
SLOW = {"robot": ROBOT, "backend": "gpm",
        "options": {"start": "all_ones", "tolerance": 1e-300, "max_iterations": 1_000_000, "time_limit": SLOW_TIME,
                    "preconditioner": "none"}}  # the paper's plain method: it runs to its time limit


@pytest.fixture(scope="module")
def traj(robot):
    return trajectory_states(robot, duration=60.0)


def ws_url(server) -> str:
    return stream_url(server.url)


def closed_with(ws) -> tuple[int, str]:
    """Read until the server closes; its close code and reason."""
    with pytest.raises(ConnectionClosed) as err:
        for _ in range(100):
            ws.recv(timeout=30)
    return err.value.rcvd.code, err.value.rcvd.reason


def states(traj, k0: int, count: int):
    for k in range(k0, k0 + count):
        yield ({"steering": traj.steering[k].tolist(), "joint_velocity": traj.joint_velocity[k].tolist()},
               traj.wrench[k].tolist())


# --- order, the connection's own Allocator, warm start -------------------------------------------------
@pytest.mark.parametrize("backend", ["osqp", "gpm"])
def test_pipelined_steps_are_answered_in_order_as_an_allocator_chains_them(server, robot, traj, backend):
    count = 25
    with StreamClient(server.url, robot=ROBOT, backend=backend) as s:
        assert s.ready["ready"] is True and s.ready["backend"] == backend and s.ready["joints"] == 8
        ids = [s.submit(st, w) for st, w in states(traj, 100, count)]
        answers = [s.receive() for _ in ids]
    assert [a["id"] for a in answers] == ids
    ref = Allocator(robot, backend=backend)
    for a, (st, w) in zip(answers, states(traj, 100, count)):
        r = ref.step(st["steering"], w, st["joint_velocity"])
        np.testing.assert_allclose(a["torques"], r.torques, rtol=0, atol=1e-12)
        assert a["iterations"] == r.iterations and a["status"] == r.status
        assert a["joint_saturation"] == r.joint_saturation.tolist()
        assert a["criterion"] == "energy" and a["backend"] == backend and "power" in a


def test_warm_start_is_carried_iterations_fall_after_the_first_step(server, traj):
    plain = {"preconditioner": "none"}  # the paper's gpm, whose iterations show the warm start clearly
    with StreamClient(server.url, robot=ROBOT, backend="gpm", options=plain) as s:
        its = [s.step(st, w)["iterations"] for st, w in states(traj, 200, 12)]
    # a fresh Allocator on each of the same steps (what /v1/allocate does: it keeps no state)
    fresh = []
    with httpx.Client(base_url=server.url, timeout=60) as c:
        for st, w in states(traj, 200, 12):
            fresh.append(c.post("/v1/allocate", json={"robot": ROBOT, "state": st, "wrench": w, "backend": "gpm",
                                                      "options": plain}).json()["iterations"])
    assert its[0] == fresh[0]
    assert max(its[1:]) < its[0]
    assert all(a <= b for a, b in zip(its[1:], fresh[1:])) and sum(its[1:]) < sum(fresh[1:]), (its, fresh)


def test_explicit_warm_start_in_a_step(server, robot):
    tau = Allocator(robot, backend="gpm").step(STATE["steering"], WRENCH, STATE["joint_velocity"]).torques
    with StreamClient(server.url, robot=ROBOT, backend="gpm") as s:
        cold = s.step(STATE, WRENCH)
        s.configure(robot=ROBOT, backend="gpm")  # a new Allocator: no warm start
        warm = s.step(STATE, WRENCH, warm_start=tau.tolist())
    assert warm["iterations"] < cold["iterations"]


def test_config_switch_replaces_robot_criterion_backend_and_warm_start(server, traj):
    inline = {"wheels": [{"x": 0.3, "y": 0.2, "radius": 0.05, "offset": 0.04, "mass": 4.0},
                         {"x": -0.3, "y": 0.2, "radius": 0.05, "offset": 0.04, "mass": 4.0},
                         {"x": -0.3, "y": -0.2, "radius": 0.05, "offset": 0.04, "mass": 4.0}],
              "platform": {"mass": 40.0}, "name": "tri"}
    with StreamClient(server.url, robot=ROBOT, backend="gpm") as s:
        first = [s.step(st, w)["iterations"] for st, w in states(traj, 300, 3)]
        ready = s.configure(robot=ROBOT, criterion="min_norm", backend="clarabel")
        assert (ready["criterion"], ready["backend"]) == ("min_norm", "clarabel")
        r = s.step(STATE, WRENCH)
        assert (r["criterion"], r["backend"]) == ("min_norm", "clarabel")
        ready = s.configure(robot=inline, backend="osqp")
        assert ready["robot"] == "tri" and ready["wheels"] == 3 and ready["joints"] == 6
        assert len(s.step({"steering": [0.0, 0.0, 0.0]}, [10.0, 0.0, 0.0])["torques"]) == 6
        with pytest.raises(StreamError) as err:  # the old robot's state no longer fits
            s.step(STATE, WRENCH)
        assert err.value.field == "state.steering"
        s.configure(robot=ROBOT, backend="gpm")  # back to gpm: a fresh Allocator, no warm start carried
        again = [s.step(st, w)["iterations"] for st, w in states(traj, 300, 3)]
    assert again == first


def test_config_message_with_options_and_limits(server, robot):
    lo, up = robot.torque_limits()
    up = up.copy()
    up[0] = 1.0
    limits = {"lower": lo.tolist(), "upper": up.tolist()}
    with StreamClient(server.url, robot=ROBOT, backend="osqp", options={"delta": 0.0}, limits=limits) as s:
        r = s.step({"steering": [0.0] * 4}, [300.0, 0.0, 0.0])
    assert r["limits"]["upper"][0] == 1.0 and r["joint_saturation"][0] == 1


# --- error frames: the stream goes on ----------------------------------------------------------------
def test_error_frames_name_the_field_and_the_stream_goes_on(server):
    with connect(ws_url(server)) as ws:
        ws.send(json.dumps({"robot": ROBOT, "backend": "osqp"}))
        assert json.loads(ws.recv(timeout=30))["ready"] is True
        frames = [
            {"id": 1, "state": {"steering": [0.1, 0.2, 0.3]}, "wrench": WRENCH},  # the library's check
            {"id": "two", "state": STATE},  # no wrench: the model's check
            {"id": 3, "state": STATE, "wrench": [1.0, 2.0]},
            {"state": STATE, "wrench": WRENCH},  # no id
            {"id": 5, "state": STATE, "wrench": WRENCH, "extra": 1},
            {"id": 6, "state": {"steering": [0.1, 0.2, 0.3, 0.4], "twist": [0, 0, 0],
                                "joint_velocity": [0] * 8}, "wrench": WRENCH},
            {"id": 7, "state": STATE, "wrench": WRENCH},
        ]
        for f in frames:
            ws.send(json.dumps(f))
        ws.send('{"id": 8, "state": {"steering": [0.1, 0.2, 0.3, 0.4]}, "wrench": [NaN, 0, 0]}')
        answers = [json.loads(ws.recv(timeout=30)) for _ in range(len(frames) + 1)]
    assert [a["id"] for a in answers] == [1, "two", 3, None, 5, 6, 7, 8]
    fields = [a["error"]["field"] for a in answers if "error" in a]
    assert fields == ["state.steering", "wrench", "wrench", "id", "extra", "state.twist", "wrench[0]"], answers
    for a in answers:
        if "error" in a:
            assert a["error"]["error"] == "invalid_input" and a["error"]["message"]
    assert "error" not in answers[6] and len(answers[6]["torques"]) == 8


def test_failed_joints_in_the_configuration(server):
    with StreamClient(server.url, robot=ROBOT, backend="osqp", failed_joints=[0, 3]) as s:
        r = s.step(STATE, WRENCH)
    assert r["torques"][0] == 0.0 and r["torques"][3] == 0.0
    assert r["fixed_joints"] == [0, 3] and r["status"] == "optimal"


def test_saturated_step_in_the_stream(server):
    with StreamClient(server.url, robot=ROBOT, backend="osqp") as s:
        r = s.step({"steering": [0.0] * 4}, [1000.0, 0.0, 0.0])
    assert r["status"] == "saturated" and r["joint_saturation"] == [1, 0] * 4
    assert r["unallocated_wrench"][0] > 500


# --- closes: malformed frames 1007, configuration errors 1008, too big 1009 ------------------------------
@pytest.mark.parametrize("frame", ["not json", "[1, 2]", "3", '"text"', "{\"id\": 1,"])
@pytest.mark.parametrize("configured", [False, True])
def test_malformed_frame_closes_with_1007_and_a_reason(server, frame, configured):
    with connect(ws_url(server)) as ws:
        if configured:
            ws.send(json.dumps({"robot": ROBOT}))
            assert json.loads(ws.recv(timeout=30))["ready"] is True
        ws.send(frame)
        code, reason = closed_with(ws)
    assert code == 1007 and ("not JSON" in reason or "not a JSON object" in reason)


def test_binary_frame_of_json_is_read_and_of_bad_utf8_closes(server):
    with connect(ws_url(server)) as ws:
        ws.send(json.dumps({"robot": ROBOT}).encode())
        assert json.loads(ws.recv(timeout=30))["ready"] is True
        ws.send(b"\xff\xfe")
        code, reason = closed_with(ws)
    assert code == 1007 and "UTF-8" in reason


@pytest.mark.parametrize("config,field", [
    ({"robot": ROBOT, "backend": "nope"}, "backend"),
    ({"robot": "no-such-robot"}, "robot"),
    ({"robot": ROBOT, "criterion": "fastest"}, "criterion"),
    ({"robot": ROBOT, "options": {"delta": -1}}, "options.delta"),
    ({"backend": "osqp"}, "robot"),
    ({"robot": ROBOT, "state": STATE}, "state"),
    ({"robot": ROBOT, "failed_joints": [8]}, "failed_joints[0]"),
    # limits every step would use: refused with the configuration, not by every step (issue 27)
    ({"robot": ROBOT, "limits": {"lower": [-1.0] * 3, "upper": [1.0] * 8}}, "limits.lower"),
    ({"robot": ROBOT, "limits": {"lower": [-1.0] * 8, "upper": [1.0] * 9}}, "limits.upper"),
    ({"robot": ROBOT, "limits": {"lower": [-1.0] * 4 + [2.0] + [-1.0] * 3, "upper": [1.0] * 8}}, "limits.lower[4]"),
    ({"robot": ROBOT, "criterion": "min_norm", "options": {"weights": [1.0, 2.0]}}, "options.weights"),
    ({"robot": ROBOT, "baselines": ["scheme3"]}, "baselines[0]"),
])
def test_configuration_error_closes_with_1008_after_an_error_frame(server, config, field):
    with connect(ws_url(server)) as ws:
        ws.send(json.dumps(config))
        error = json.loads(ws.recv(timeout=30))["error"]
        code, reason = closed_with(ws)
    assert code == 1008 and reason.startswith("configuration: ") and field in reason
    assert error["field"] == field and error["error"] == "invalid_input"
    assert len(reason.encode()) <= 123


def test_configuration_error_mid_stream_closes_after_the_earlier_answers(server):
    with connect(ws_url(server)) as ws:
        ws.send(json.dumps({"robot": ROBOT}))
        assert json.loads(ws.recv(timeout=30))["ready"] is True
        ws.send(json.dumps({"id": 1, "state": STATE, "wrench": WRENCH}))
        ws.send(json.dumps({"config": {"robot": ROBOT, "backend": "nope"}}))
        ws.send(json.dumps({"id": 2, "state": STATE, "wrench": WRENCH}))
        assert json.loads(ws.recv(timeout=30))["id"] == 1
        assert json.loads(ws.recv(timeout=30))["error"]["field"] == "backend"
        code, _ = closed_with(ws)
    assert code == 1008


def test_client_raises_stream_closed_on_a_refused_configuration(server):
    with pytest.raises(StreamClosed) as err:
        with StreamClient(server.url, robot=ROBOT, backend="nope"):
            pass
    assert err.value.code == 1008 and err.value.kind == "invalid_input" and err.value.field == "backend"


def test_frame_over_the_cap_closes_with_1009(stream_server):
    with connect(ws_url(stream_server)) as ws:
        ws.send(json.dumps({"robot": ROBOT}))
        ready = json.loads(ws.recv(timeout=30))
        assert ready["max_frame_bytes"] == STREAM_MAX_FRAME
        ok = json.dumps({"id": 1, "state": STATE, "wrench": WRENCH, "pad": ""})
        ws.send(ok.replace('"pad": ""', '"pad": "' + "x" * (STREAM_MAX_FRAME - len(ok) - 10) + '"'))
        assert json.loads(ws.recv(timeout=30))["error"]["field"] == "pad"  # under the cap: an error frame
        ws.send(json.dumps({"id": 2, "state": STATE, "wrench": WRENCH, "pad": "x" * STREAM_MAX_FRAME}))
        code, reason = closed_with(ws)
    assert code == 1009 and "PCW_STREAM_MAX_FRAME_BYTES" in reason


@pytest.mark.parametrize("size,compression", [(10_000_000, None), (17_000_000, None), (10_000_000, "deflate")])
def test_a_huge_first_frame_gets_a_close_frame_not_a_dropped_connection(auth_server, size, compression):
    """`pcw-allocator serve` refuses a frame far over the cap in uvicorn's WebSocket layer, before buffering it:
    the close frame (1009) reaches the client, which before api.wsprotocol saw a reset (1006) for 10 MB."""
    headers = {"Authorization": f"Bearer {TOKEN}"}
    with connect(ws_url(auth_server), additional_headers=headers, max_size=None, compression=compression) as ws:
        pad = np.random.default_rng(size).bytes(size // 2).hex()  # incompressible
        with pytest.raises(ConnectionClosed) as err:
            ws.send(json.dumps({"robot": ROBOT, "pad": pad}))
            ws.recv(timeout=60)
    assert err.value.rcvd is not None and err.value.rcvd.code == 1009, err.value


# --- steps in flight -------------------------------------------------------------------------------------
def test_steps_beyond_the_in_flight_cap_get_an_error_frame_in_their_turn(stream_server):
    cap = STREAM_MAX_IN_FLIGHT
    with connect(ws_url(stream_server)) as ws:
        ws.send(json.dumps(SLOW))
        assert json.loads(ws.recv(timeout=30))["max_in_flight"] == cap
        for k in range(2 * cap):  # sent at once: the first is still solving (0.3 s) when the last arrives
            ws.send(json.dumps({"id": k, "state": STATE, "wrench": WRENCH}))
        answers = [json.loads(ws.recv(timeout=60)) for _ in range(2 * cap)]
        assert [a["id"] for a in answers] == list(range(2 * cap))
        assert all("torques" in a for a in answers[:cap])
        assert all(a["error"]["error"] == "too_many_in_flight" for a in answers[cap:])
        ws.send(json.dumps({"id": "after", "state": STATE, "wrench": WRENCH}))  # the stream goes on
        assert "torques" in json.loads(ws.recv(timeout=60))


def test_a_client_that_does_not_read_is_closed(stream_server):
    with connect(ws_url(stream_server)) as ws:
        ws.send(json.dumps(SLOW))
        assert json.loads(ws.recv(timeout=30))["ready"] is True
        try:
            for k in range(8 * STREAM_MAX_IN_FLIGHT):
                ws.send(json.dumps({"id": k, "state": STATE, "wrench": WRENCH}))
        except ConnectionClosed as closed:  # the server may close before the client has sent them all
            assert closed.rcvd is not None, closed
            code, reason = closed.rcvd.code, closed.rcvd.reason
        else:
            code, reason = closed_with(ws)
    assert code == 1008 and "read the answers" in reason


# --- auth ------------------------------------------------------------------------------------------------
def test_no_token_needed_when_none_is_set(server):
    with StreamClient(server.url, robot=ROBOT, token="anything") as s:
        assert "torques" in s.step(STATE, WRENCH)


@pytest.mark.parametrize("token", [None, "wrong", ""])
def test_handshake_without_the_token_is_refused_with_401(auth_server, token):
    with pytest.raises(StreamClosed) as err:
        with StreamClient(auth_server.url, robot=ROBOT, token=token):
            pass
    assert err.value.status == 401 and err.value.kind == "unauthorized"


def test_token_in_the_url_is_never_read(auth_server):
    with pytest.raises(InvalidStatus) as err:
        with connect(ws_url(auth_server) + f"?token={TOKEN}"):
            pass
    assert err.value.response.status_code == 401
    with pytest.raises(ValueError):
        StreamClient(auth_server.url + f"/v1/stream?token={TOKEN}")


def test_handshake_with_the_token_streams(auth_server):
    with StreamClient(auth_server.url, robot=ROBOT, backend="osqp", token=TOKEN) as s:
        assert "torques" in s.step(STATE, WRENCH)


# --- 16 streams, one of them slow, and /healthz -----------------------------------------------------------
def test_sixteen_streams_with_a_slow_backend_among_them_and_healthz_stays_responsive(server, traj):
    slow_steps, fast_steps, fast_count = 40, 20, 15
    done: dict[str, float] = {}
    solve_ms: dict[str, float] = {}  # each stream's total solve time, as its answers report it
    errors: list[BaseException] = []
    barrier = threading.Barrier(fast_count + 1)
    t0 = [0.0]

    def slow():
        try:
            with StreamClient(server.url, **SLOW) as s:
                barrier.wait()
                for st, w in states(traj, 0, slow_steps):
                    r = s.step(st, w)
                    assert r["iterations"] > 100  # the plain method working hard
                    solve_ms["slow"] = solve_ms.get("slow", 0.0) + r["solve_time_ms"]
            done["slow"] = time.perf_counter() - t0[0]
        except BaseException as e:  # noqa: BLE001 - reported by the test
            errors.append(e)

    def fast(i):
        try:
            with StreamClient(server.url, robot=ROBOT, backend="osqp") as s:
                barrier.wait()
                for st, w in states(traj, 10 * i, fast_steps):
                    r = s.step(st, w)
                    assert r["status"] in ("optimal", "saturated")
                    solve_ms[f"fast{i}"] = solve_ms.get(f"fast{i}", 0.0) + r["solve_time_ms"]
            done[f"fast{i}"] = time.perf_counter() - t0[0]
        except BaseException as e:  # noqa: BLE001
            errors.append(e)

    t0[0] = time.perf_counter()
    threads = [threading.Thread(target=slow)]
    threads += [threading.Thread(target=fast, args=(i,)) for i in range(fast_count - 1)]
    # the 16th stream: this thread, also polling /healthz
    for t in threads:
        t.start()
    health = []
    with StreamClient(server.url, robot=ROBOT, backend="osqp") as s, httpx.Client(base_url=server.url) as c:
        barrier.wait()
        for st, w in states(traj, 500, fast_steps):
            s.step(st, w)
            h0 = time.perf_counter()
            assert c.get("/healthz").status_code == 200
            health.append(time.perf_counter() - h0)
        while "slow" not in done and not errors and time.perf_counter() - t0[0] < 60:
            h0 = time.perf_counter()
            assert c.get("/healthz").status_code == 200
            health.append(time.perf_counter() - h0)
            time.sleep(0.05)
    for t in threads:
        t.join(120)
    assert not errors, errors
    # it really was slow: its solves took seconds, several times any fast stream's (whose reported solve times
    # include waiting for the interpreter while 16 streams share 2 cores: 0.15-0.36 s here, against 3.2 s)
    assert solve_ms["slow"] >= 1000.0, solve_ms
    assert solve_ms["slow"] >= 3 * max(v for k, v in solve_ms.items() if k != "slow"), solve_ms
    fast_done = max(v for k, v in done.items() if k != "slow")
    assert fast_done < done["slow"], done  # every fast stream finished while the slow one was still solving
    # /healthz never waits for the slow stream: typically a few ms, and never anywhere near the slow stream's
    # whole run (what it would wait if the slow solves held the event loop or the endpoints' threads); the
    # bounds are loose because the machine running the tests is shared. Measured on an idle 2-core machine
    # (session 10): median 0.118 s, half the polls behind the GIL that the 16 streams' Python solves share (the
    # same code passed at < 0.1 s beside other jobs); never a whole slow step
    assert float(np.median(health)) < SLOW_TIME, sorted(health)
    assert max(health) < slow_steps * SLOW_TIME, sorted(health)[-5:]


def test_the_example_script_drives_the_paper_trajectory(server):
    import os
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]
    env = dict(os.environ, PYTHONPATH=str(repo))
    out = subprocess.run([sys.executable, str(repo / "docs/examples/stream_paper_trajectory.py"), "--url", server.url,
                          "--duration", "2"], cwd=repo, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "steps: 21 (osqp, energy)" in out.stdout and "round trip: p50" in out.stdout
