"""Built-in robot descriptions (docs/spec.md section 5). Each is the inline robot object of docs/spec.md section 6.

Parameters the paper does not give are marked and justified in docs/model.md.
"""

from __future__ import annotations

import copy
from typing import Any

_HALF = 0.25  # half the side L = 0.5 m of the square platform

PAPER_4PCW: dict[str, Any] = {
    "name": "paper-4pcw",
    "description": "The paper's simulation robot (Sec. 5): square 0.5 m platform, one PCW at each corner.",
    "wheels": [
        {
            "x": sx * _HALF,
            "y": sy * _HALF,
            "radius": 0.05,
            "offset": 0.046,
            "mass": 5.0,
            # not in the paper: hub-motor wheel ~1.6 kg as a solid disc of radius 0.05 m, 1/2 m r^2 = 0.002
            "rolling_inertia": 0.002,
            # not in the paper: the 5 kg caster module about its steering axis, ~5 kg at ~0.045 m, 0.01
            "steering_inertia": 0.01,
        }
        # counter-clockwise from the front-left corner
        for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))
    ],
    "platform": {
        "mass": 52.0,
        # not in the paper: a uniform 52 kg square plate of side 0.5 m, m L^2 / 6 = 2.167 kg m^2
        "inertia": 52.0 * 0.5**2 / 6.0,
        "com": [0.0, 0.0],
    },
    "motor": {"rolling_torque": 6.0, "steering_torque": 8.0},
    # Eq. 33 with N = 72 kg * 9.81 / 4 = 176.6 N per wheel. The paper gives neither coefficient, only the
    # resulting limits 5.3 N m (rolling) and 4.6 N m (steering); these coefficients reproduce them:
    # 176.6 * 0.600 * 0.050 = 5.30 and 176.6 * 0.5663 * 0.046 = 4.60.
    "traction": {"rolling_coulomb": 0.600, "steering_coulomb": 0.5663, "viscous": 0.0},
}

# The same robot with rigid-body dynamics (docs/spec.md section 9): each PCW's 5 kg as the bodies of
# docs/paper-4pcw.urdf, a 3.4 kg caster link on its steering axis and a 1.6 kg wheel at its centre (not in the
# paper: docs/model.md). Its lumped parameters are the preset's: I_r = 0.002, I_s = 0.0056144 + 0.001
# + 1.6 * 0.046^2 = 0.01 kg m^2.
PCW_BODIES = {"caster": {"mass": 3.4, "com": [0.0, 0.0], "yaw_inertia": 0.0056144},
              "wheel": {"mass": 1.6, "axle_inertia": 0.002, "yaw_inertia": 0.001},
              "rotor": {"rolling": 0.0, "steering": 0.0}}
PAPER_4PCW_RIGID = {
    **PAPER_4PCW,
    "name": "paper-4pcw-rigid",
    "description": "paper-4pcw with rigid-body dynamics: each PCW a 3.4 kg caster link on its steering axis and "
                   "a 1.6 kg wheel (the bodies of docs/paper-4pcw.urdf).",
    "wheels": [{"x": w["x"], "y": w["y"], "radius": w["radius"], "offset": w["offset"],
                "bodies": copy.deepcopy(PCW_BODIES)} for w in PAPER_4PCW["wheels"]],
    "dynamics": "rigid",
}


def _with_transmission(name: str, description: str, transmission: dict, motor: dict, energy: dict) -> dict:
    """paper-4pcw-rigid (the bodies of docs/paper-4pcw.urdf, rigid-body dynamics) with geared motors behind
    `transmission` on every wheel (no rotor inertias: docs/model.md, "Rotor inertias")."""
    d: dict = copy.deepcopy(PAPER_4PCW_RIGID)
    d.update(name=name, description=description, motor=motor, energy=energy)
    for w in d["wheels"]:
        w["transmission"] = dict(transmission)
    return d


# Illustrative, not measured (docs/model.md, "Transmissions"): 24 V motors of k_t = k_e = 0.035 (N m/A, V s/rad)
# and R = 0.3 Ohm (stall 2.8 N m, no load 686 rad/s), rated 0.5 N m, behind 12:1 (rolling) and 16:1 (steering)
# gears, so that the rated torques give the paper's 6 and 8 N m at the joints; kappa_b = R / k_t^2 (Eq. M2) and
# kappa_a the paper's Table 1 value carried to the motor (kappa_a n: the same watts per joint torque).
_MOTOR_24V = {"voltage": 24.0, "torque_constant": 0.035, "back_emf_constant": 0.035, "resistance": 0.3}
_GEARED_MOTORS = {"rolling_torque": 0.5, "steering_torque": 0.5, "rolling_curve": dict(_MOTOR_24V),
                  "steering_curve": dict(_MOTOR_24V)}
_MOTOR_ENERGY = {"rolling_kappa_a": 3.39 * 12, "rolling_kappa_b": "motor", "steering_kappa_a": 2.98 * 16,
                 "steering_kappa_b": "motor"}

COUPLED_4PCW = _with_transmission(
    "coupled-4pcw", "The paper robot with XR4000-style coupled casters: the wheel is driven through the steering "
    "axis (coupling 1: with the rolling motor held, a radian of steering rolls the wheel back a radian), 12:1 "
    "and 16:1 gears, 24 V motors with torque-speed limits.",
    {"kind": "coupled", "coupling": 1.0, "rolling_ratio": 12.0, "steering_ratio": 16.0}, _GEARED_MOTORS,
    _MOTOR_ENERGY)

# a differential gear: motor 1 at 12 (rho_dot + 0.75 phi_dot), motor 2 at 12 (rho_dot - 0.75 phi_dot); both motors
# roll and steer (the steering reduction 12 * 0.75 * 2 = 18 when they turn against each other)
DIFFERENTIAL_4PCW = _with_transmission(
    "differential-4pcw", "The paper robot with differential casters: two motors per caster through a differential "
    "gear (ros2_control's DifferentialTransmission), both rolling and steering; 24 V motors with torque-speed "
    "limits.",
    {"kind": "differential", "actuator_reduction": [12.0, 12.0], "joint_reduction": [1.0, 0.75]},
    {**_GEARED_MOTORS, "steering_torque": 0.5},
    {"rolling_kappa_a": 3.39 * 12, "rolling_kappa_b": "motor", "steering_kappa_a": 3.39 * 12,
     "steering_kappa_b": "motor"})

PRESETS = {"paper-4pcw": PAPER_4PCW, "paper-4pcw-rigid": PAPER_4PCW_RIGID, "coupled-4pcw": COUPLED_4PCW,
           "differential-4pcw": DIFFERENTIAL_4PCW}


def preset(name: str) -> dict:
    """A deep copy of the named preset description."""
    return copy.deepcopy(PRESETS[name])
