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

PRESETS = {"paper-4pcw": PAPER_4PCW, "paper-4pcw-rigid": PAPER_4PCW_RIGID}


def preset(name: str) -> dict:
    """A deep copy of the named preset description."""
    return copy.deepcopy(PRESETS[name])
