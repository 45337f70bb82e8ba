"""The inscribed polygon's trade-off for friction circles (docs/solvers.md, "Friction circles"):
`python -m studies.traction_polygon` prints, per number of sides k, osqp's median step time and the energy
gap against clarabel's exact cones on random steps of the paper robot with circle traction."""

from __future__ import annotations

import copy
import time

import numpy as np

from allocator import Allocator, load_robot
from allocator.presets import preset


def circle_robot(mu: float = 0.6, com_height: float = 0.3):
    d = copy.deepcopy(preset("paper-4pcw"))
    d["traction"] = dict(d["traction"], model="circle", mu=mu)
    d["platform"] = dict(d["platform"], com_height=com_height)
    return load_robot(d)


def main(steps: int = 60, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    cases = [(rng.uniform(-np.pi, np.pi, 4), rng.normal(size=3) * np.array([150, 150, 30]), rng.normal(size=8) * 2)
             for _ in range(steps)]
    robot = circle_robot()

    def median_ms(alloc: Allocator) -> float:
        t = []
        for phi, F, qd in cases:
            t0 = time.perf_counter()
            alloc.step(phi, F, qd)
            t.append(time.perf_counter() - t0)
        return float(np.median(t) * 1e3)
    exact = Allocator(robot, "energy", "clarabel")
    E = [exact.step(phi, F, qd) for phi, F, qd in cases]
    print(f"clarabel (cones) median {median_ms(exact):.3f} ms")
    for k in (4, 6, 8, 12, 16, 24, 32, 64):
        alloc = Allocator(robot, "energy", "osqp", polygon_sides=k)
        P = [alloc.step(phi, F, qd) for phi, F, qd in cases]
        gaps = [(p.objective - e.objective) / abs(e.objective) for p, e in zip(P, E)
                if p.status == e.status == "optimal"]
        print(f"k={k:3d} cos(pi/k)={np.cos(np.pi / k):.4f} osqp {median_ms(alloc):.3f} ms  median gap "
              f"{np.median(gaps):.1e}  max gap {np.max(gaps):.1e}  saturated {sum(p.status != 'optimal' for p in P)}"
              f" (exact {sum(e.status != 'optimal' for e in E)})")


if __name__ == "__main__":
    main()
