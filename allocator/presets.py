"""Built-in robot descriptions (SPEC section 5). Each is the inline robot object of SPEC section 6.

Parameters the paper does not give are marked and justified in docs/model.md.
"""

from __future__ import annotations

import copy

_HALF = 0.25  # half the side L = 0.5 m of the square platform

PAPER_4PCW = {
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

PRESETS = {"paper-4pcw": PAPER_4PCW}


def preset(name: str) -> dict:
    """A deep copy of the named preset description."""
    return copy.deepcopy(PRESETS[name])
