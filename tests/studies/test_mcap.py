"""MCAP runs (studies/mcap_io.py, `pcw-allocator replay`, `pcw-allocator scenario --mcap`): a run written
here with the mcap library directly is replayed, and the output is checked against the model and the
messages' own JSON schemas."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from allocator import load_robot
from studies.cli import main as cli_main
from studies.mcap_io import joint_saturation

ROBOT = load_robot("paper-4pcw")
STEPS = [  # (steering, wrench, joint velocity, twist)
    ([0.1, 0.2, 0.3, 0.4], [20.0, -10.0, 3.0], [1, 0, 1, 0, 1, 0, 1, 0], None),
    ([0.0, 0.0, 0.0, 0.0], [5.0, 0.0, 0.0], [2, 0, 2, 0, 2, 0, 2, 0], None),
    # 1000 N: more than four wheels can push (4 x 5.3 N m / 0.05 m = 424 N)
    ([0.0, 0.0, 0.0, 0.0], [1000.0, 0.0, 0.0], [0.5, 0, 0.5, 0, 0.5, 0, 0.5, 0], None),
    ([0.3, -0.2, 1.0, 2.0], [-8.0, 12.0, -1.5], None, [0.4, -0.1, 0.2]),
]
T0 = 1_700_000_000_000_000_000  # log times of the recording (ns), kept in the output


def write_run(path, steps=STEPS, topic="/pcw/input"):
    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(name="pcw_allocator.Input", encoding="jsonschema", data=b'{"type": "object"}')
        cid = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        for k, (phi, F, qd, tw) in enumerate(steps):
            msg = {"time": 0.1 * k, "steering": phi, "wrench": F}
            if qd is not None:
                msg["joint_velocity"] = qd
            if tw is not None:
                msg["twist"] = tw
            w.add_message(cid, log_time=T0 + k * 100_000_000, publish_time=T0 + k * 100_000_000,
                          data=json.dumps(msg).encode())
        w.finish()


def read_all(path) -> dict:
    """{topic: [(log_time, message, channel, schema)]}."""
    out: dict = {}
    with path.open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            out.setdefault(channel.topic, []).append((message.log_time, json.loads(message.data), channel, schema))
    return out


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    d = tmp_path_factory.mktemp("mcap")
    run, out = d / "run.mcap", d / "out.mcap"
    write_run(run)
    assert cli_main(["replay", str(run), "--robot", "paper-4pcw", "--backend", "clarabel", "--out", str(out),
                     "--no-progress"]) == 0
    return read_all(out)


def test_channels_foxglove_opens(replayed):
    jsonschema = pytest.importorskip("jsonschema")
    assert set(replayed) == {"/pcw/input", "/pcw/torques", "/pcw/saturation", "/pcw/unallocated_wrench",
                             "/pcw/power", "/pcw/solve"}
    for topic, rows in replayed.items():
        assert len(rows) == len(STEPS), topic
        assert [t for t, *_ in rows] == [T0 + k * 100_000_000 for k in range(len(STEPS))]
        for _, msg, channel, schema in rows:
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            jsonschema.validate(msg, json.loads(schema.data))  # every message fits its own schema


def test_torques_meet_the_wrench_within_the_limits(replayed):
    for k, (phi, F, qd, tw) in enumerate(STEPS):
        tau = np.array(replayed["/pcw/torques"][k][1]["torques"])
        sat = replayed["/pcw/saturation"][k][1]
        lo, up = np.array(sat["lower"]), np.array(sat["upper"])
        assert np.all(tau >= lo - 1e-12) and np.all(tau <= up + 1e-12)
        np.testing.assert_allclose(lo, ROBOT.torque_limits(qd if qd is not None else
                                                           ROBOT.joint_velocity(phi, tw))[0])
        miss = np.asarray(F) - ROBOT.constraint_matrix(phi).T @ tau
        u = replayed["/pcw/unallocated_wrench"][k][1]
        if k == 2:
            assert sat["status"] == "saturated" and sat["saturated"]
            np.testing.assert_allclose([u["fx"], u["fy"], u["mz"]], miss, atol=1e-6)
            assert u["fx"] > 500  # at most 424 N of the 1000 N
        else:
            assert sat["status"] == "optimal"
            np.testing.assert_allclose(miss, 0, atol=1e-6)
            assert (u["fx"], u["fy"], u["mz"]) == (0, 0, 0)


def test_saturation_flags_mark_the_joints_at_a_limit(replayed):
    sat = replayed["/pcw/saturation"][2][1]
    tau = np.array(replayed["/pcw/torques"][2][1]["torques"])
    flags = np.array(sat["joint_saturation"])
    # pushing 1000 N straight ahead with the wheels aligned: every rolling motor at its upper limit
    assert flags[0::2].tolist() == [1, 1, 1, 1]
    np.testing.assert_allclose(tau[0::2], np.array(sat["upper"])[0::2], rtol=1e-9)
    assert replayed["/pcw/saturation"][0][1]["joint_saturation"] == [0] * 8


def test_power_is_the_energy_model(replayed):
    for k, (phi, _, qd, tw) in enumerate(STEPS):
        tau = np.array(replayed["/pcw/torques"][k][1]["torques"])
        q = np.asarray(qd, float) if qd is not None else ROBOT.constraint_matrix(phi) @ np.asarray(tw)
        p = replayed["/pcw/power"][k][1]
        loss = np.sum(ROBOT.kappa_b * tau**2 + ROBOT.kappa_a * np.abs(tau))
        output = np.sum(np.maximum(tau * q, 0))
        assert p["loss"] == pytest.approx(loss, rel=1e-9) and p["output"] == pytest.approx(output, abs=1e-9)
        assert p["total"] == pytest.approx(loss + output, rel=1e-9)


def test_torques_by_joint_name(tmp_path):
    run, out = tmp_path / "run.mcap", tmp_path / "out.mcap"
    write_run(run, STEPS[:1])
    from pathlib import Path

    urdf = Path(__file__).resolve().parents[2] / "docs" / "paper-4pcw.urdf"
    assert cli_main(["replay", str(run), "--robot", str(urdf), "--backend", "clarabel", "--out", str(out),
                     "--no-progress"]) == 0
    msg = read_all(out)["/pcw/torques"][0][1]
    assert list(msg["by_joint"]) == ["fl_rolling", "fl_steering", "rl_rolling", "rl_steering", "rr_rolling",
                                     "rr_steering", "fr_rolling", "fr_steering"]
    assert list(msg["by_joint"].values()) == msg["torques"]


def test_a_bad_step_names_it_and_leaves_no_file(tmp_path, capsys):
    run, out = tmp_path / "run.mcap", tmp_path / "out.mcap"
    write_run(run, [STEPS[0], ([0.1, 0.2], [1.0, 0.0, 0.0], None, None)])
    assert cli_main(["replay", str(run), "--backend", "clarabel", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "message 1" in err and "steering" in err
    assert not out.exists()


def test_wrong_topic_and_not_mcap(tmp_path, capsys):
    run = tmp_path / "run.mcap"
    write_run(run, topic="/other")
    assert cli_main(["replay", str(run), "--out", str(tmp_path / "o.mcap"), "--no-progress"]) == 2
    assert "no messages on topic '/pcw/input'" in capsys.readouterr().err
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    assert cli_main(["replay", str(bad), "--out", str(tmp_path / "o.mcap"), "--no-progress"]) == 2
    assert "not a readable MCAP" in capsys.readouterr().err


def test_scenario_exports_the_paper_run(tmp_path):
    path = tmp_path / "scenario.mcap"
    assert cli_main(["scenario", "--mcap", str(path), "--every", "100000", "--backend", "clarabel"]) == 0
    topics = read_all(path)
    inputs = topics["/pcw/input"]
    assert len(inputs) == 1257 and len(topics["/pcw/pose"]) == 1257 and len(topics["/pcw/torques"]) == 1257
    times = np.array([m["time"] for _, m, *_ in inputs])
    np.testing.assert_allclose(np.diff(times), 0.1, atol=1e-9)  # docs/spec.md section 5: every 0.1 s over 40 pi s
    assert times[-1] == pytest.approx(125.6)
    for k in (0, 400, 1256):  # the trajectory starts and ends at rest at the origin (Eq. 41)
        msg, tau = inputs[k][1], np.array(topics["/pcw/torques"][k][1]["torques"])
        np.testing.assert_allclose(ROBOT.constraint_matrix(msg["steering"]).T @ tau, msg["wrench"], atol=1e-6)
    assert topics["/pcw/pose"][0][1]["x"] == pytest.approx(0, abs=1e-12)


def test_joint_saturation_tolerance():
    lo, up = np.array([-5.0, -1.0, 0.0]), np.array([5.0, 1.0, 0.0])
    assert joint_saturation([5.0 - 5e-9, -1.0 + 1e-9, 0.0], lo, up) == [1, -1, 0]
    assert joint_saturation([5.0 - 7e-9, 0.5, 0.0], lo, up) == [0, 0, 0]
