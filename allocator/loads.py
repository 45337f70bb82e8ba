"""Where the robot's weight is and where the floor holds it up: the inputs of the load split (docs/model.md,
"Normal forces", Eqs. T1-T5 of allocator.traction).

The split belongs to the dynamics model (docs/spec.md section 9):

- `paper`: the paper's own loads, one static N per wheel (Eq. 33's): each PCW's mass and its support at its
  steering axis p_i, whatever the steering;
- `rigid`: the physics: each tyre touches the floor at its contact point p_i - b_i e_i(phi_i), and the masses
  are where the bodies put them, the platform's at its mass centre, each caster link's at p_i + d_c,i(phi_i)
  and each wheel's at its centre (above the contact point), so the loads change with the steering.

Either way N is the least-norm N >= 0 balancing the weight and the moments about the horizontal axes
(allocator.traction.normal_forces): exact for three wheels, and for more (statically indeterminate on a rigid
platform) the split of identical unilateral springs under it.
"""

from __future__ import annotations

import numpy as np

from .bodies import Bodies, caster_com_offset, wheel_centre_offset


def contact_points(x: np.ndarray, y: np.ndarray, offset: np.ndarray, steering: np.ndarray) -> tuple[np.ndarray,
                                                                                                    np.ndarray]:
    """The tyres' contact points p_i - b_i e_i(phi_i) in the platform frame: (x_c, y_c), each shape (n,)."""
    return x - offset * np.cos(steering), y - offset * np.sin(steering)


def mass_centre(masses: np.ndarray, points: np.ndarray) -> tuple[float, float]:
    """The mass centre of point masses (k,) at points (k, 2)."""
    c = masses @ points / masses.sum()
    return float(c[0]), float(c[1])


def body_masses(x: np.ndarray, y: np.ndarray, offset: np.ndarray, bodies: Bodies, platform_mass: float,
                platform_com: tuple[float, float], steering: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every body's mass (2n + 1,) and horizontal position (2n + 1, 2) at this steering: the platform, the
    caster links at p_i + d_c,i(phi_i), the wheels at p_i - b_i e_i(phi_i)."""
    p = np.column_stack([x, y])
    masses = np.concatenate([[platform_mass], bodies.caster_mass, bodies.wheel_mass])
    points = np.vstack([np.asarray(platform_com, dtype=float)[None, :], p + caster_com_offset(bodies, steering),
                        p + wheel_centre_offset(offset, steering)])
    return masses, points
