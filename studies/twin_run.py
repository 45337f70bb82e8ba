"""A physics twin's run step by step, as the service's page reads it (issue 31 item 4, docs/ui.md).

`pcw-allocator simulate` writes OUT/simulate.json (the run's summary, docs/twin.md) and, beside it,
OUT/simulate_run.json: that summary under "summary" and every control tick of the closed loop under
"ticks" (compact JSON, one array per quantity, tick k first). The page plays it beside the model's
open-loop run of the same mission: the twin's pose against the reference, its torques, its contact forces
and grip, the energy so far, and the ticks where it saturated or a loaded wheel slid.

The per-tick energy is the ticks' own: each control tick's torques (held over the period) at the joint
velocities MuJoCo reports at the tick, through docs/spec.md section 3's exact power, summed over the
periods (rectangle rule). The run's measured energy, from every physics step, is the summary's
`energy.measured_j`; the two differ by the velocities' change within a period.
"""

from __future__ import annotations

import numpy as np

from allocator.energy import joint_power

FORMAT = "pcw-allocator twin run 1"
LOADED = 0.05  # a wheel carrying at least this fraction of its static load is loaded (as simulate's summary)


def tick_power(torques: np.ndarray, joint_velocity: np.ndarray, kappa_a: np.ndarray, kappa_b: np.ndarray) -> np.ndarray:
    """(T,) exact electrical power of each tick's torques at its joint velocities (W), docs/spec.md section 3."""
    return np.array([float(joint_power(t, q, kappa_a, kappa_b).sum()) for t, q in zip(torques, joint_velocity)])


def energy_so_far(power: np.ndarray, period: float) -> np.ndarray:
    """(T,) energy up to the start of each tick (J): the ticks' power held over their periods."""
    return np.concatenate([[0.0], np.cumsum(power[:-1]) * period])


def sliding_wheels(run) -> np.ndarray:
    """(T, n) whether a loaded wheel slides at a tick: its friction use at SLIDING of mu N or more while it
    carries at least LOADED of its static load (the rule of simulate's summary, docs/twin.md)."""
    from twin.simulation import SLIDING

    loaded = run.data["contact_force"][..., 2] > LOADED * run.robot.normal_force
    return (run.utilisation() >= SLIDING) & loaded


def run_record(run, summary: dict) -> dict:
    """The run step by step (module docstring) for OUT/simulate_run.json: `summary` (simulate.json's),
    the mission, the robot's description, the friction coefficient and the control period, and `ticks`."""
    d = run.data
    robot = run.robot
    power = tick_power(d["torques"], d["joint_velocity"], robot.kappa_a, robot.kappa_b)
    f = d["contact_force"]
    rounded = lambda a, digits=6: np.round(np.asarray(a, dtype=float), digits).tolist()  # noqa: E731
    ticks = {
        "time": rounded(d["time"], 9),
        "pose": rounded(d["pose"], 7), "reference": rounded(d["reference"], 7),
        "position_error_mm": rounded(1e3 * run.position_error, 4),
        "heading_error_mrad": rounded(1e3 * run.heading_error, 4),
        "steering": rounded(d["steering"], 7), "joint_velocity": rounded(d["joint_velocity"], 6),
        "wrench": rounded(d["wrench"], 5), "torques": rounded(d["torques"], 7),
        "status": [str(s) for s in d["status"]],
        "joint_saturation": np.asarray(d["joint_saturation"], dtype=int).tolist(),
        "power": rounded(power, 5), "energy": rounded(energy_so_far(power, run.control_period), 6),
        "normal_force": rounded(f[..., 2], 4), "friction_force": rounded(f[..., :2], 4),
        "utilisation": rounded(run.utilisation(), 5), "slip_speed": rounded(d["slip"], 6),
        "sliding": sliding_wheels(run).astype(int).tolist(),
    }
    if "demand_scale" in d:  # the demand limit's fraction of the PD's command kept (twin.demand; 1: all of it)
        ticks["demand_scale"] = rounded(d["demand_scale"], 5)
    return {"format": FORMAT, "mission": summary.get("mission"), "mission_title": summary.get("mission_title"),
            "backend": summary.get("backend"), "criterion": summary.get("criterion"),
            "robot": robot.to_description(), "mu": run.mu, "control_period": run.control_period,
            "summary": summary, "ticks": ticks}
