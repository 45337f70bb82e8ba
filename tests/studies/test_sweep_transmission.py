"""Sweeps over a robot with transmissions (issue 30): the rows' energies are the motors' (kappa on the motor
torques, [tau_m q_dot_m]+ with q_dot_m = G q_dot), checked against the same task stepped here by hand with
G written out, and the schemes' references are the motors' minimum-norm torques on C_m = G C."""

from __future__ import annotations

import numpy as np
import pytest

from studies.sweep import run_sweep

SPEC = """
name = "coupled"
[base]
robot = "coupled-4pcw"
duration = 1.0
criterion = "energy"
backend = "clarabel"
options = { delta = 0.0 }
references = ["scheme1"]
[grid]
"robot.wheels[*].transmission.coupling" = [0.0, 1.0]
"""


def _by_hand(coupling: float) -> tuple[float, float]:
    from allocator import Allocator, load_robot
    from allocator.presets import preset
    from allocator.trajectory import PaperTrajectory, trajectory_states

    desc = preset("coupled-4pcw")
    for w in desc["wheels"]:
        w["transmission"]["coupling"] = coupling
    robot = load_robot(desc)
    G = np.kron(np.eye(4), [[12.0, 12.0 * coupling], [0.0, 16.0]])
    st = trajectory_states(robot, PaperTrajectory(1.0), duration=1.0)
    a = Allocator(robot, "energy", "clarabel", delta=0.0)
    tau = np.array([a.step(p, f, q).torques for p, f, q in zip(st.steering, st.wrench, st.joint_velocity)])
    ref = np.array([np.linalg.pinv((G @ robot.constraint_matrix(p)).T) @ f for p, f in zip(st.steering, st.wrench)])
    qm = st.joint_velocity @ G.T
    ka, kb = robot.kappa_a, robot.kappa_b

    def energy(t):
        p = (kb * t**2 + ka * np.abs(t) + np.maximum(t * qm, 0)).sum(axis=1)
        return float(np.sum(0.5 * (p[1:] + p[:-1]) * np.diff(st.time)))
    return energy(tau), energy(ref)


def test_sweep_energies_are_the_motors(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC)
    out = run_sweep(str(spec), str(tmp_path / "out"), serial=True, progress=False, quiet=True)
    df = out.results
    assert len(df) == 2 and df["error"].isna().all(), df.get("error")
    for _, row in df.iterrows():
        e, e1 = _by_hand(row["robot.wheels[*].transmission.coupling"])
        assert row["energy_total_J"] == pytest.approx(e, rel=1e-9)
        assert row["scheme1_energy_total_J"] == pytest.approx(e1, rel=1e-9)
    assert df["energy_total_J"].nunique() == 2  # the coupling changes the motors' energy
