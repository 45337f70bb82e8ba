"""URDF robots (allocator.urdf): the paper robot's URDF in docs/ is the preset, robots built here as URDF text
from known parameters come back with those parameters, and malformed files fail naming what is wrong."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from allocator import AllocationInputError, Allocator, load_robot
from allocator.robot import build_robot
from allocator.urdf import urdf_description
from studies.cli import main as cli_main

REPO = Path(__file__).resolve().parents[2]
PAPER_URDF = REPO / "docs" / "paper-4pcw.urdf"
SIDE = {"motor": {"rolling_torque": 7.0, "steering_torque": 9.0},
        "energy": {"rolling_kappa_a": 3.0, "rolling_kappa_b": 2.0, "steering_kappa_a": 2.5, "steering_kappa_b": 1.5}}


def _inertial(mass, com=(0, 0, 0), diag=(0, 0, 0)):
    return (f'<inertial><origin xyz="{com[0]!r} {com[1]!r} {com[2]!r}"/><mass value="{mass!r}"/>'
            f'<inertia ixx="{diag[0]!r}" ixy="0" ixz="0" iyy="{diag[1]!r}" iyz="0" izz="{diag[2]!r}"/></inertial>')


def caster_urdf(wheels, platform, *, name="test", steer_axis="0 0 1", wheel_axis=None, cylinder="collision",
                cyl_rpy="1.5707963267948966 0 0", yaw=None, extra_platform="") -> str:
    """A URDF of PCWs. wheels: dicts with x, y, radius, offset, caster (mass, com, diag), wheel (mass, diag),
    and optionally yaw (rad) of the steering origin, compensated inside the caster so that the wheel still
    trails along -x at zero angles (the reader must follow the frames)."""
    parts = [f'<robot name="{name}">', '<link name="base">', _inertial(**platform), '</link>', extra_platform]
    for i, w in enumerate(wheels):
        a = w.get("yaw", 0.0) if yaw is None else yaw
        c, s = math.cos(a), math.sin(a)
        # wheel centre at (-b, 0) in the platform frame = R(a)^T (-b, 0) in the steering frame
        dx, dy = -w["offset"] * c, w["offset"] * s
        geom = f'<origin rpy="{cyl_rpy}"/><geometry><cylinder radius="{w["radius"]!r}" length="0.03"/></geometry>'
        caster_yaw = f"0 0 {-a!r}"
        wheel_axis = wheel_axis or "0 1 0"
        parts += [
            f'<joint name="steer{i}" type="continuous"><parent link="base"/><child link="caster{i}"/>'
            f'<origin xyz="{w["x"]!r} {w["y"]!r} 0" rpy="0 0 {a!r}"/><axis xyz="{steer_axis}"/></joint>',
            f'<link name="caster{i}">{_inertial(**w["caster"])}</link>',
            f'<joint name="wheel{i}" type="continuous"><parent link="caster{i}"/><child link="wheel{i}"/>'
            f'<origin xyz="{dx!r} {dy!r} -0.1" rpy="{caster_yaw}"/><axis xyz="{wheel_axis}"/></joint>',
            f'<link name="wheel{i}">{_inertial(**w["wheel"])}'
            + (f'<{cylinder}>{geom}</{cylinder}>' if cylinder else '') + '</link>',
        ]
    parts.append('</robot>')
    return "\n".join(parts)


def expected_description(wheels, platform, platform_extra=()) -> dict:
    """What the reader must find, from the parallel-axis theorem worked out here by hand."""
    rows = []
    for w in wheels:
        mc, com, dc = w["caster"]["mass"], w["caster"].get("com", (0, 0, 0)), w["caster"].get("diag", (0, 0, 0))
        mw, dw = w["wheel"]["mass"], w["wheel"].get("diag", (0, 0, 0))
        a = w.get("yaw", 0.0)  # the caster link's frame is the steering joint's, turned by the yaw a
        along, across = math.cos(a) * com[0] - math.sin(a) * com[1], math.sin(a) * com[0] + math.cos(a) * com[1]
        bodies = {"caster": {"mass": mc, "com": [along, across], "yaw_inertia": dc[2]},
                  "wheel": {"mass": mw, "axle_inertia": dw[1], "yaw_inertia": dw[2]}}
        rows.append({"x": w["x"], "y": w["y"], "radius": w["radius"], "offset": w["offset"], "mass": mc + mw,
                     "rolling_inertia": dw[1],
                     "steering_inertia": dc[2] + mc * (com[0] ** 2 + com[1] ** 2) + dw[2] + mw * w["offset"] ** 2,
                     "bodies": bodies})
    pm, pcom, pd = platform["mass"], platform.get("com", (0, 0, 0)), platform.get("diag", (0, 0, 0))
    masses = [(pm, np.array(pcom[:2], float), pd[2])]
    masses += [(m, np.array(c[:2], float), izz) for m, c, izz in platform_extra]
    total = sum(m for m, _, _ in masses)
    com = sum(m * c for m, c, _ in masses) / total
    inertia = sum(izz + m * float((c - com) @ (c - com)) for m, c, izz in masses)
    return {"wheels": rows, "platform": {"mass": total, "inertia": inertia, "com": com.tolist()}, **SIDE}


def _write(tmp_path, text, side=SIDE, name="robot.urdf", side_suffix=".toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    if side is not None:
        if side_suffix == ".json":
            p.with_name(p.name + ".json").write_text(json.dumps(side))
        else:
            lines = []
            for table, values in side.items():
                lines.append(f"[{table}]")
                lines += [f"{k} = {v!r}" for k, v in values.items()]
            p.with_name(p.name + ".toml").write_text("\n".join(lines) + "\n")
    return p


def assert_same_model(a, b, rng, rtol=1e-12, atol=1e-12):
    """Every matrix of the model equal: C, Cdot, Lambda, mu, limits (at rest and moving), energy coefficients."""
    assert a.n == b.n
    for _ in range(5):
        phi = rng.uniform(-np.pi, np.pi, a.n)
        twist = rng.normal(size=3)
        qd = rng.normal(size=a.m)
        np.testing.assert_allclose(a.constraint_matrix(phi), b.constraint_matrix(phi), rtol=rtol, atol=atol)
        np.testing.assert_allclose(a.mass_matrix(phi), b.mass_matrix(phi), rtol=rtol, atol=atol)
        np.testing.assert_allclose(a.bias_wrench(phi, twist), b.bias_wrench(phi, twist), rtol=rtol, atol=atol)
        for la, lb in zip(a.torque_limits(qd), b.torque_limits(qd)):
            np.testing.assert_allclose(la, lb, rtol=rtol, atol=atol)
    np.testing.assert_allclose(a.platform_mass_matrix(), b.platform_mass_matrix(), rtol=rtol, atol=atol)
    np.testing.assert_allclose(a.normal_force, b.normal_force, rtol=rtol, atol=atol)
    np.testing.assert_array_equal(a.kappa_a, b.kappa_a)
    np.testing.assert_array_equal(a.kappa_b, b.kappa_b)
    np.testing.assert_array_equal(a.motor_limit, b.motor_limit)


# --- the paper robot -------------------------------------------------------------------------------------
def test_paper_urdf_with_paper_dynamics_is_the_preset_exactly():
    from allocator.urdf import load_urdf

    urdf, preset = load_urdf(PAPER_URDF, {"dynamics": "paper"}), load_robot("paper-4pcw")
    rng = np.random.default_rng(17)
    assert_same_model(urdf, preset, rng, rtol=0, atol=0)  # bit for bit
    d = urdf.to_description()
    d.pop("joint_names")
    for w in d["wheels"]:
        w.pop("bodies")
    assert d == preset.to_description()
    lo, up = urdf.torque_limits()
    assert up[0] == pytest.approx(5.2974) and up[1] == pytest.approx(4.5999, abs=1e-4)  # the paper's 5.3 / 4.6


def test_paper_urdf_has_rigid_bodies_by_default():
    """The file's own links (comments in docs/paper-4pcw.urdf): caster 3.4 kg on the steering axis, izz
    0.0056144; wheel 1.6 kg at its centre, iyy 0.002 (axle), izz 0.001 (yaw); no rotors."""
    robot = load_robot(PAPER_URDF)
    assert robot.dynamics == "rigid"
    for i in range(4):
        assert robot.bodies.wheel(i) == {
            "caster": {"mass": 3.4, "com": [0.0, 0.0], "yaw_inertia": pytest.approx(0.0056144)},
            "wheel": {"mass": 1.6, "axle_inertia": pytest.approx(0.002), "yaw_inertia": pytest.approx(0.001)},
            "rotor": {"rolling": 0.0, "steering": 0.0}}
    # the paper's lumped parameters of the same bodies are the preset's
    np.testing.assert_allclose(robot.joint_mass, load_robot("paper-4pcw").joint_mass, rtol=1e-12)


def test_wheel_mass_centre_off_the_wheel_centre(tmp_path):
    wheels = three_wheels()
    wheels[1]["wheel"]["com"] = (0.01, 0.0, 0.0)
    wheels[1]["wheel"]["diag"] = (0.0004, 0.001, 0.0004)
    text = caster_urdf(wheels, {"mass": 30.0})
    e = _error(tmp_path, text)
    assert e.field == "links.wheel1.inertial" and "mass centre" in str(e)


def test_paper_urdf_joint_names_key_results():
    robot = load_robot(PAPER_URDF)  # a PathLike works too
    assert robot.joint_labels() == ("fl_rolling", "fl_steering", "rl_rolling", "rl_steering", "rr_rolling",
                                    "rr_steering", "fr_rolling", "fr_steering")
    r = Allocator(robot, "energy", "clarabel").step([0.1, 0.2, 0.3, 0.4], [20.0, -10.0, 3.0])
    named = robot.by_joint_name(r.torques)
    assert list(named.values()) == [float(t) for t in r.torques]
    assert named["rl_steering"] == float(r.torques[3])
    # a preset without names gets the default ones
    assert load_robot("paper-4pcw").joint_labels()[:3] == ("rolling_1", "steering_1", "rolling_2")


def test_robot_import_prints_a_loadable_description(capsys):
    assert cli_main(["robot", "import", str(PAPER_URDF)]) == 0
    desc = json.loads(capsys.readouterr().out)
    assert desc["joint_names"][0] == "fl_rolling"
    assert_same_model(build_robot(desc), load_robot(PAPER_URDF), np.random.default_rng(1), rtol=0, atol=0)
    assert_same_model(build_robot({**desc, "dynamics": "paper"}), load_robot("paper-4pcw"),
                      np.random.default_rng(1), rtol=0, atol=0)


def test_import_reaches_the_service_model():
    from api.models import InlineRobot

    desc = urdf_description(PAPER_URDF)
    assert InlineRobot.model_validate(desc).joint_names == desc["joint_names"]


# --- robots built here -----------------------------------------------------------------------------------
def three_wheels():
    return [
        {"x": 0.3, "y": 0.0, "radius": 0.06, "offset": 0.04, "caster": {"mass": 2.0, "com": (-0.01, 0.005, -0.02),
                                                                       "diag": (0.001, 0.001, 0.002)},
         "wheel": {"mass": 1.0, "diag": (0.0005, 0.0018, 0.0005)}},
        {"x": -0.15, "y": 0.26, "radius": 0.05, "offset": 0.03, "caster": {"mass": 1.5, "diag": (0, 0, 0.001)},
         "wheel": {"mass": 0.8, "diag": (0.0004, 0.001, 0.0004)}, "yaw": 2.0},
        {"x": -0.15, "y": -0.26, "radius": 0.07, "offset": 0.05, "caster": {"mass": 2.5, "diag": (0, 0, 0.003)},
         "wheel": {"mass": 1.2, "diag": (0.0006, 0.003, 0.0006)}, "yaw": -1.0},
    ]


def test_three_wheel_urdf(tmp_path):
    platform = {"mass": 30.0, "com": (0.02, -0.01, 0.1), "diag": (1.0, 1.0, 1.7)}
    wheels = three_wheels()
    path = _write(tmp_path, caster_urdf(wheels, platform))
    robot = load_robot(str(path))
    want = build_robot(expected_description(wheels, platform))
    assert robot.n == 3
    np.testing.assert_allclose(robot.offset, [0.04, 0.03, 0.05], rtol=1e-12)
    np.testing.assert_allclose(robot.radius, [0.06, 0.05, 0.07])
    np.testing.assert_allclose(robot.wheel_mass, [3.0, 2.3, 3.7])
    np.testing.assert_allclose(robot.steering_inertia,
                               [0.002 + 2.0 * (0.01**2 + 0.005**2) + 0.0005 + 1.0 * 0.04**2,
                                0.001 + 0.0004 + 0.8 * 0.03**2, 0.003 + 0.0006 + 1.2 * 0.05**2], rtol=1e-12)
    assert robot.com == pytest.approx((0.02, -0.01))
    assert robot.joint_labels() == ("wheel0", "steer0", "wheel1", "steer1", "wheel2", "steer2")
    assert robot.motor_limit.tolist() == [7.0, 9.0] * 3
    assert_same_model(robot, want, np.random.default_rng(3))


def test_six_wheel_urdf_with_parts_fixed_to_the_platform(tmp_path):
    wheels = []
    for k in range(6):
        a = 2 * math.pi * k / 6
        wheels.append({"x": 0.4 * math.cos(a), "y": 0.4 * math.sin(a), "radius": 0.05 + 0.005 * k,
                       "offset": 0.03 + 0.004 * k, "caster": {"mass": 1.0 + 0.1 * k, "diag": (0, 0, 0.002)},
                       "wheel": {"mass": 0.5, "diag": (0.0003, 0.0011, 0.0003)}, "yaw": 0.5 * k})
    platform = {"mass": 60.0, "diag": (2.0, 2.0, 3.0)}
    # a 4 kg battery fixed under the platform at (0.1, 0.05), itself 0.02 kg m^2 about its centre
    extra = ('<joint name="battery_mount" type="fixed"><parent link="base"/><child link="battery"/>'
             '<origin xyz="0.1 0.05 -0.05"/></joint>'
             f'<link name="battery">{_inertial(4.0, diag=(0.01, 0.01, 0.02))}</link>')
    path = _write(tmp_path, caster_urdf(wheels, platform, extra_platform=extra), side_suffix=".json")
    robot = load_robot(str(path))
    want = build_robot(expected_description(wheels, platform, [(4.0, (0.1, 0.05), 0.02)]))
    assert robot.n == 6 and robot.platform_mass == 64.0
    assert robot.com == pytest.approx((0.4 / 64, 0.2 / 64))
    assert_same_model(robot, want, np.random.default_rng(6))
    # the allocation agrees too
    phi, F = np.linspace(-1, 1, 6), [15.0, 5.0, -2.0]
    np.testing.assert_allclose(Allocator(robot, "energy", "clarabel").step(phi, F).torques,
                               Allocator(want, "energy", "clarabel").step(phi, F).torques, atol=1e-7)


def test_options_override_the_side_file(tmp_path):
    path = _write(tmp_path, caster_urdf(three_wheels(), {"mass": 30.0}))
    robot = load_robot(path)
    assert robot.motor_limit[0] == 7.0
    from allocator.urdf import load_urdf

    other = load_urdf(path, {"motor": {"rolling_torque": 3.0, "steering_torque": 4.0}, "name": "renamed"})
    assert other.motor_limit.tolist()[:2] == [3.0, 4.0] and other.name == "renamed"
    assert other.kappa_a[0] == 3.0  # energy still from the side file


# --- what fails, and how --------------------------------------------------------------------------------
def _error(tmp_path, text, side=SIDE) -> AllocationInputError:
    path = _write(tmp_path, text, side=side)
    with pytest.raises(AllocationInputError) as e:
        load_robot(str(path))
    return e.value


def test_missing_side_file_names_it(tmp_path):
    e = _error(tmp_path, caster_urdf(three_wheels(), {"mass": 30.0}), side=None)
    assert e.field == "motor"
    assert str(tmp_path / "robot.urdf.toml") in e.message and "robot.urdf.json" in e.message


def test_side_file_without_energy(tmp_path):
    e = _error(tmp_path, caster_urdf(three_wheels(), {"mass": 30.0}), side={"motor": SIDE["motor"]})
    assert e.field == "energy" and "energy coefficients" in e.message and "has none" in e.message


def test_wheel_axis_not_horizontal(tmp_path):
    e = _error(tmp_path, caster_urdf(three_wheels(), {"mass": 30.0}, yaw=0.0, wheel_axis="0 1 0.2"))
    assert e.field == "joints.wheel0.axis" and "not horizontal" in e.message


def test_missing_cylinder(tmp_path):
    e = _error(tmp_path, caster_urdf(three_wheels(), {"mass": 30.0}, cylinder=None))
    assert e.field == "links.wheel0" and "no cylinder" in e.message


def test_visual_cylinder_is_enough(tmp_path):
    path = _write(tmp_path, caster_urdf(three_wheels(), {"mass": 30.0}, cylinder="visual"))
    np.testing.assert_allclose(load_robot(str(path)).radius, [0.06, 0.05, 0.07])


def test_cylinder_across_the_wheel_axis(tmp_path):
    e = _error(tmp_path, caster_urdf(three_wheels(), {"mass": 30.0}, cyl_rpy="0 0 0"))
    assert e.field == "links.wheel0.collision" and "not along the wheel axis" in e.message


def test_steering_axis_not_vertical(tmp_path):
    e = _error(tmp_path, caster_urdf(three_wheels(), {"mass": 30.0}, steer_axis="0.1 0 1"))
    assert e.field == "joints.steer0.axis" and "not vertical" in e.message


def test_steering_axis_down(tmp_path):
    e = _error(tmp_path, caster_urdf(three_wheels(), {"mass": 30.0}, steer_axis="0 0 -1"))
    assert e.field == "joints.steer0.axis" and "-z" in e.message


def test_wheel_not_trailing_along_minus_x(tmp_path):
    text = caster_urdf(three_wheels(), {"mass": 30.0}).replace(
        '<origin xyz="0.3 0.0 0" rpy="0 0 0.0"/>', '<origin xyz="0.3 0.0 0" rpy="0 0 0.5"/>')
    e = _error(tmp_path, text)
    assert e.field == "joints.steer0.origin" and "28.6479 deg" in e.message


def test_not_a_urdf(tmp_path):
    e = _error(tmp_path, "<robot name='x'><link name='a'>")
    assert e.field == "robot" and "cannot parse" in e.message


def test_one_caster_is_not_a_robot(tmp_path):
    e = _error(tmp_path, caster_urdf(three_wheels()[:1], {"mass": 30.0}))
    assert e.field == "robot" and "at least 2" in e.message
