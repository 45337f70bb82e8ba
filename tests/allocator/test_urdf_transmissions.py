"""URDF <transmission> elements (issue 30): ros2_control's and the classic form, against ros2_control's
published joint-to-actuator maps (transmission_interface's headers) and against the presets they describe."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from allocator import AllocationInputError, Allocator, load_robot

DOCS = Path(__file__).resolve().parents[2] / "docs"
PAPER = (DOCS / "paper-4pcw.urdf").read_text()


def _urdf(tmp_path: Path, block: str) -> Path:
    """docs/paper-4pcw.urdf with `block` before </robot>, next to a copy of its side file."""
    path = tmp_path / "robot.urdf"
    path.write_text(PAPER.replace("</robot>", block + "</robot>"))
    shutil.copy(DOCS / "paper-4pcw.urdf.toml", tmp_path / "robot.urdf.toml")
    return path


def _ros2(*transmissions: str) -> str:
    return '<ros2_control name="s" type="system">' + "".join(transmissions) + "</ros2_control>"


@pytest.mark.parametrize("name", ["coupled-4pcw", "differential-4pcw"])
def test_shipped_urdfs_load_as_their_presets(name):
    """docs/<name>.urdf with its side file is the preset: the same G per wheel, limits, energy coefficients,
    and the same allocation bit for bit."""
    urdf, preset = load_robot(DOCS / f"{name}.urdf"), load_robot(name)
    assert np.array_equal(urdf.transmission.gears, preset.transmission.gears)
    for a, b in zip(urdf.torque_limits(), preset.torque_limits()):
        assert np.array_equal(a, b)
    assert np.array_equal(urdf.kappa_a, preset.kappa_a) and np.array_equal(urdf.kappa_b, preset.kappa_b)
    qd = np.linspace(-20, 20, 8)
    for a, b in zip(urdf.torque_limits(qd), preset.torque_limits(qd)):
        assert np.array_equal(a, b)
    ra = Allocator(urdf, "energy", "clarabel").step([0.1, 0.2, 0.3, 0.4], [20.0, -10.0, 3.0], qd)
    rb = Allocator(preset, "energy", "clarabel").step([0.1, 0.2, 0.3, 0.4], [20.0, -10.0, 3.0], qd)
    assert np.array_equal(ra.torques, rb.torques) and np.array_equal(ra.joint_torques, rb.joint_torques)
    assert urdf.joint_labels()[:2] == ("fl_rolling", "fl_steering")


def test_coupled_urdf_is_ros2_controls_four_bar_linkage():
    """FourBarLinkageTransmission (four_bar_linkage_transmission.hpp), joint to actuator velocity:
    qdot_a1 = n_j1 n_a1 qdot_j1, qdot_a2 = n_a2 (qdot_j1 + n_j2 qdot_j2), with joint 1 the steering and
    joint 2 the wheel joint, actuator 1 in the steering slot, actuator 2 in the rolling slot."""
    robot = load_robot(DOCS / "coupled-4pcw.urdf")
    a1, a2, j1, j2 = 16.0, 12.0, 1.0, 1.0
    rho, phi = 0.7, -1.3
    qd = np.tile([rho, phi], 4)
    qm = robot.transmission.motor_velocity(qd)
    assert qm[1] == pytest.approx(j1 * a1 * phi)  # actuator 1: steering motor
    assert qm[0] == pytest.approx(a2 * (phi + j2 * rho))  # actuator 2: rolling motor


def test_classic_simple_transmissions_are_gears(tmp_path):
    """The classic form (top-level <transmission>, <type>, the actuator's <mechanicalReduction>) per joint:
    SimpleTransmission qdot_a = n qdot_j; a caster without one stays direct."""
    block = "".join(f"""<transmission name="t_{j}"><type>transmission_interface/SimpleTransmission</type>
      <joint name="{j}"><hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface></joint>
      <actuator name="m_{j}"><mechanicalReduction>{n}</mechanicalReduction></actuator></transmission>"""
                    for j, n in (("fl_rolling", 20), ("fl_steering", -25), ("rl_rolling", 8)))
    robot = load_robot(_urdf(tmp_path, block))
    G = robot.transmission.gears
    assert np.array_equal(G[0], [[20, 0], [0, -25]]) and np.array_equal(G[1], [[8, 0], [0, 1]])
    assert np.array_equal(G[2], np.eye(2)) and np.array_equal(G[3], np.eye(2))


def test_ros2_control_simple_transmission_takes_the_joints_reduction(tmp_path):
    """ros2_control's SimpleTransmissionLoader builds the transmission from the joint's mechanical_reduction."""
    block = _ros2("""<transmission name="t"><plugin>transmission_interface/SimpleTransmission</plugin>
      <joint name="rr_rolling" role="joint1"><mechanical_reduction>30.5</mechanical_reduction></joint>
      </transmission>""")
    robot = load_robot(_urdf(tmp_path, block))
    assert np.array_equal(robot.transmission.gears[2], [[30.5, 0], [0, 1]])


def test_differential_roles_in_any_file_order(tmp_path):
    """Roles, not the order in the file, say which joint is joint 1 (DifferentialTransmission's j_1)."""
    block = _ros2("""<transmission name="t"><plugin>transmission_interface/DifferentialTransmission</plugin>
      <joint name="fr_steering" role="joint2"><mechanical_reduction>0.5</mechanical_reduction></joint>
      <actuator name="b" role="actuator2"><mechanical_reduction>-10</mechanical_reduction></actuator>
      <joint name="fr_rolling" role="joint1"><mechanical_reduction>2</mechanical_reduction></joint>
      <actuator name="a" role="actuator1"><mechanical_reduction>10</mechanical_reduction></actuator>
      </transmission>""")
    robot = load_robot(_urdf(tmp_path, block))
    assert np.array_equal(robot.transmission.gears[3], [[10 * 2, 10 * 0.5], [-10 * 2, 10 * 0.5]])


@pytest.mark.parametrize("block, field", [
    (_ros2("""<transmission name="t"><plugin>transmission_interface/Harmonic</plugin>
       <joint name="fl_rolling"/></transmission>"""), "transmissions.t.type"),
    (_ros2("""<transmission name="t"><plugin>transmission_interface/SimpleTransmission</plugin>
       <joint name="nope"><mechanical_reduction>2</mechanical_reduction></joint></transmission>"""),
     "transmissions.t.joint"),
    (_ros2("""<transmission name="t"><plugin>transmission_interface/SimpleTransmission</plugin>
       <joint name="fl_rolling"><mechanical_reduction>two</mechanical_reduction></joint></transmission>"""),
     "transmissions.t.joint"),
    (_ros2("""<transmission name="t"><plugin>transmission_interface/DifferentialTransmission</plugin>
       <actuator name="a" role="actuator1"/><actuator name="b" role="actuator2"/>
       <joint name="fl_rolling" role="joint1"/><joint name="rl_steering" role="joint2"/></transmission>"""),
     "transmissions.t"),
    (_ros2("""<transmission name="t"><plugin>transmission_interface/DifferentialTransmission</plugin>
       <actuator name="a" role="actuator1"><mechanical_reduction>1</mechanical_reduction></actuator>
       <actuator name="b" role="actuator2"><mechanical_reduction>1</mechanical_reduction></actuator>
       <joint name="fl_rolling" role="joint1"><mechanical_reduction>1</mechanical_reduction></joint>
       <joint name="fl_steering" role="joint2"><mechanical_reduction>1e-12</mechanical_reduction></joint>
       </transmission>"""), "wheels[0].transmission.matrix"),
])
def test_bad_transmission_elements_name_the_element(tmp_path, block, field):
    with pytest.raises(AllocationInputError) as e:
        load_robot(_urdf(tmp_path, block))
    assert e.value.field == field
