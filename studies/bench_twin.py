"""The physics twin's targets (issue 25, docs/twin.md): the paper mission in MuJoCo with rigid feed-forward.

`measure(quick)` runs `pcw-allocator simulate`'s loop on the paper mission (Eq. 41, k = 1, the robot
paper-4pcw-rigid: the URDF's mass split), physics 1 kHz, control 100 Hz, osqp / energy, in process, and
reports:

- `twin_tracking_rms_mm`: the position tracking error's RMS over the run (mm), target < 1;
- `twin_energy_prediction_error`: |E_predicted - E_measured| / E_measured, the energy the rigid model
  predicts along the reference against the energy measured from MuJoCo's actuator torques and joint
  velocities (docs/spec.md section 3), target < 0.01.

`quick` cuts the mission to its first QUICK_SECONDS s. Without MuJoCo (the `[twin]` extra) both targets are
reported as not measured, with the reason.
"""

from __future__ import annotations

QUICK_SECONDS = 10.0
GOALS = {"twin_tracking_rms_mm": 1.0, "twin_energy_prediction_error": 0.01}


def _not_measured(why: str) -> dict:
    from .benchtools import target

    return {"skipped": why, "targets": [target(n, None, "", goal=g, op="<=", not_measured=why)
                                        for n, g in GOALS.items()]}


def measure(quick: bool = False) -> dict:
    try:
        import mujoco  # noqa: F401
    except ModuleNotFoundError:
        return _not_measured("MuJoCo is not installed: pip install -e '.[twin]' (docs/twin.md)")
    from allocator import load_robot
    from twin.mjcf import ContactSettings

    from .benchtools import target
    from .simulate import in_process, run_one
    from .simulate_missions import paper_mission

    mission = paper_mission(1.0)
    robot = load_robot(mission.robot)
    duration = QUICK_SECONDS if quick else None
    r = run_one(robot, mission, lambda: in_process(robot, "energy", "osqp", {}), "rigid",
                ContactSettings(timestep=1e-3), control_rate=100.0, duration=duration, progress=False)
    r.pop("_run")
    rms = r["tracking"]["position_rms_mm"]
    err = abs(r["energy"]["prediction_error"])
    cut = f", first {QUICK_SECONDS:g} s" if quick else ""
    method = (f"paper mission (k = 1{cut}) on {robot.name} in "
              "MuJoCo, 1 kHz physics, 100 Hz control, osqp/energy, rigid feed-forward plus PD")
    return {"run": r, "targets": [
        target("twin_tracking_rms_mm", rms, "position tracking error, RMS (mm), measured in MuJoCo",
               goal=GOALS["twin_tracking_rms_mm"], op="<=", method=method,
               heading_rms_mrad=r["tracking"]["heading_rms_mrad"], position_max_mm=r["tracking"]["position_max_mm"]),
        target("twin_energy_prediction_error", err, "|predicted - measured| / measured energy",
               goal=GOALS["twin_energy_prediction_error"], op="<=", method=method,
               measured_j=r["energy"]["measured_j"], predicted_j=r["energy"]["predicted_j"]),
    ]}
