"""Rigid-body dynamics (allocator.rigid, docs/spec.md section 9) against routes that share no code with it: the bodies'
kinetic energies computed one by one in the world frame from the full configuration (X, Y, theta, rho, phi),
the no-slip joint rates solved numerically from the wheel centres' world velocities (not through C), and the
Lagrange-d'Alembert equations with numerical derivatives of that kinetic energy; and the paper's model where
the two coincide."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from allocator import load_robot
from allocator.errors import AllocationInputError
from allocator.robot import build_robot
from robotgen import random_description


def random_bodies(rng: np.random.Generator, radius: float) -> dict:
    return {"caster": {"mass": float(rng.uniform(0.5, 4)), "com": [float(rng.uniform(-0.04, 0.02)),
                                                                  float(rng.uniform(-0.02, 0.02))],
                       "yaw_inertia": float(rng.uniform(1e-3, 1e-2))},
            "wheel": {"mass": float(rng.uniform(0.5, 3)), "axle_inertia": float(rng.uniform(1e-3, 4e-3)),
                      "yaw_inertia": float(rng.uniform(5e-4, 2e-3))},
            "rotor": {"rolling": float(rng.uniform(0, 3e-3)), "steering": float(rng.uniform(0, 3e-3))}}


def rigid_robot(seed: int, n: int):
    rng = np.random.default_rng(seed)
    d = random_description(rng, n, com=[float(rng.uniform(-0.05, 0.05)), float(rng.uniform(-0.05, 0.05))])
    for w in d["wheels"]:
        for key in ("mass", "rolling_inertia", "steering_inertia"):
            w.pop(key)
        w["bodies"] = random_bodies(rng, w["radius"])
    robot = build_robot(d)
    assert robot.dynamics == "rigid"
    return robot, d


# --- the independent model: positions in the world, velocities by hand, energy body by body -----------------
def rot(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s], [s, c]])


J90 = np.array([[0.0, -1.0], [1.0, 0.0]])  # d/da rot(a) = rot(a) J90


class World:
    """The robot in the world: q = (X, Y, theta, rho_1..n, phi_1..n); every body's world velocity and the
    kinetic energy sum over bodies, from the description's numbers only."""

    def __init__(self, desc: dict) -> None:
        self.w = desc["wheels"]
        self.n = len(self.w)
        p = desc["platform"]
        self.mp, self.Ip, self.c = p["mass"], p["inertia"], np.array(p.get("com", [0.0, 0.0]))

    def split(self, q):
        n = self.n
        return q[:2], q[2], q[3:3 + n], q[3 + n:]

    def kinetic_energy(self, q: np.ndarray, qd: np.ndarray) -> float:
        _, th, _, phi = self.split(q)
        Pd, thd, rhod, phid = self.split(qd)
        R = rot(th)
        v = Pd + thd * R @ J90 @ self.c
        T = 0.5 * self.mp * v @ v + 0.5 * self.Ip * thd**2
        for i, w in enumerate(self.w):
            b = w["bodies"]
            p = np.array([w["x"], w["y"]])
            a = np.array(b["caster"]["com"])
            Rp = rot(phi[i])
            # caster mass centre: P + R(theta) (p + R(phi) a)
            vc = Pd + thd * R @ J90 @ (p + Rp @ a) + R @ (phid[i] * Rp @ J90 @ a)
            # wheel centre: P + R(theta) (p - b e(phi))
            e = Rp[:, 0]
            vw = Pd + thd * R @ J90 @ (p - w["offset"] * e) - R @ (w["offset"] * phid[i] * J90 @ e)
            yaw = thd + phid[i]
            T += 0.5 * b["caster"]["mass"] * vc @ vc + 0.5 * b["caster"]["yaw_inertia"] * yaw**2
            T += 0.5 * b["wheel"]["mass"] * vw @ vw + 0.5 * b["wheel"]["yaw_inertia"] * yaw**2
            T += 0.5 * (b["wheel"]["axle_inertia"] + b["rotor"]["rolling"]) * rhod[i] ** 2
            T += 0.5 * b["rotor"]["steering"] * phid[i] ** 2
        return T

    def wheel_centre_velocity(self, q, qd, i):
        _, th, _, phi = self.split(q)
        Pd, thd, _, phid = self.split(qd)
        w = self.w[i]
        e = rot(phi[i])[:, 0]
        p = np.array([w["x"], w["y"]])
        return Pd + thd * rot(th) @ J90 @ (p - w["offset"] * e) - rot(th) @ (w["offset"] * phid[i] * J90 @ e)

    def constrained_rates(self, q: np.ndarray, u: np.ndarray) -> np.ndarray:
        """q_dot for the body twist u: (X, Y)_dot = R v, theta_dot = omega, and per wheel the phi_dot that
        makes the wheel centre's world velocity lateral-free (solved numerically: it is affine in phi_dot)
        and rho_dot = its rolling component / r."""
        n = self.n
        _, th, _, phi = self.split(q)
        qd = np.zeros(3 + 2 * n)
        qd[:2] = rot(th) @ u[:2]
        qd[2] = u[2]
        for i, w in enumerate(self.w):
            lateral = rot(th + phi[i])[:, 1]
            v0 = self.wheel_centre_velocity(q, qd, i)
            qd1 = qd.copy()
            qd1[3 + n + i] = 1.0
            v1 = self.wheel_centre_velocity(q, qd1, i) - v0
            qd[3 + n + i] = -(lateral @ v0) / (lateral @ v1)
            vw = self.wheel_centre_velocity(q, qd, i)
            qd[3 + i] = rot(th + phi[i])[:, 0] @ vw / w["radius"]
        return qd

    def speed_basis(self, q):
        """S(q): the columns q_dot of u = e_1, e_2, e_3 (q_dot is linear in u)."""
        return np.column_stack([self.constrained_rates(q, e) for e in np.eye(3)])

    def momentum(self, q, qd):
        """dT/dq_dot = M(q) q_dot, M by polarisation (T is exactly quadratic in q_dot)."""
        k = len(q)
        E = np.eye(k)
        t = np.array([self.kinetic_energy(q, E[j]) for j in range(k)])
        M = np.empty((k, k))
        for j in range(k):
            for m in range(j, k):
                M[j, m] = M[m, j] = (t[j] if j == m else
                                     self.kinetic_energy(q, E[j] + E[m]) - t[j] - t[m]) * (2.0 if j == m else 1.0)
        return M @ qd

    def energy_gradient(self, q, qd, h=1e-6):
        g = np.empty(len(q))
        for j in range(len(q)):
            dq = np.zeros(len(q))
            dq[j] = h
            g[j] = (self.kinetic_energy(q + dq, qd) - self.kinetic_energy(q - dq, qd)) / (2 * h)
        return g

    def lagrange_wrench(self, q, u, ud, h=3e-6, substeps=2):
        """F = S^T (d/dt dT/dq_dot - dT/dq) (Lagrange-d'Alembert projected on the allowed motions) along the
        motion with twist u + t ud: the time derivative by central differences of RK4-integrated states."""
        def flow(t_end):
            qq, t, dt = q.copy(), 0.0, t_end / substeps
            for _ in range(substeps):
                def f(tt, x):
                    return self.constrained_rates(x, u + tt * ud)
                k1 = f(t, qq)
                k2 = f(t + dt / 2, qq + dt / 2 * k1)
                k3 = f(t + dt / 2, qq + dt / 2 * k2)
                k4 = f(t + dt, qq + dt * k3)
                qq, t = qq + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), t + dt
            return qq, self.constrained_rates(qq, u + t_end * ud)
        (qp, qdp), (qm, qdm) = flow(h), flow(-h)
        dpdt = (self.momentum(qp, qdp) - self.momentum(qm, qdm)) / (2 * h)
        qd = self.constrained_rates(q, u)
        return self.speed_basis(q).T @ (dpdt - self.energy_gradient(q, qd))


def random_state(rng, n):
    q = np.concatenate([rng.normal(size=2), [rng.uniform(-np.pi, np.pi)], rng.normal(size=n),
                        rng.uniform(-np.pi, np.pi, n)])
    u = rng.normal(size=3) * np.array([1.0, 1.0, 1.5])
    ud = rng.normal(size=3) * np.array([2.0, 2.0, 3.0])
    return q, u, ud


# --- the checks ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n", [3, 4, 6])
def test_kinetic_energy_is_the_sum_of_the_bodies(n):
    robot, desc = rigid_robot(10 + n, n)
    world = World(desc)
    rng = np.random.default_rng(n)
    for _ in range(20):
        q, u, _ = random_state(rng, n)
        phi = q[3 + n:]
        T = world.kinetic_energy(q, world.constrained_rates(q, u))
        assert 0.5 * u @ robot.mass_matrix(phi) @ u == pytest.approx(T, rel=1e-12)


@pytest.mark.parametrize("n", [3, 4, 6])
def test_no_slip_rates_of_the_world_model_are_C(n):
    """The independent model's joint rates are the project's C xdot (so its Lagrangian is the same system)."""
    robot, desc = rigid_robot(20 + n, n)
    world = World(desc)
    rng = np.random.default_rng(n)
    q, u, _ = random_state(rng, n)
    qd = world.constrained_rates(q, u)
    Cu = robot.joint_velocity(q[3 + n:], u)
    np.testing.assert_allclose(qd[3:3 + n], Cu[0::2], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(qd[3 + n:], Cu[1::2], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("n", [3, 4, 6])
def test_required_wrench_is_lagrange_dalembert(n):
    """Lambda u_dot + mu against S^T (d/dt dT/dq_dot - dT/dq) by numerical derivatives, at random states."""
    robot, desc = rigid_robot(30 + n, n)
    world = World(desc)
    rng = np.random.default_rng(100 + n)
    for _ in range(4):
        q, u, ud = random_state(rng, n)
        phi = q[3 + n:]
        F = robot.required_wrench(phi, u, ud)
        ref = world.lagrange_wrench(q, u, ud)
        np.testing.assert_allclose(F, ref, rtol=1e-6, atol=1e-6 * np.abs(ref).max())
        # and mu alone (u_dot = 0)
        ref0 = world.lagrange_wrench(q, u, np.zeros(3))
        np.testing.assert_allclose(robot.bias_wrench(phi, u), ref0, rtol=1e-6, atol=1e-6 * np.abs(ref).max())


def coincident(desc: dict) -> tuple[dict, dict]:
    """The same robot twice: with bodies where the two models coincide (every PCW's mass at its wheel centre,
    its I_r as the wheel's axle inertia and its I_s as the steering rotor) and without bodies (paper)."""
    paper = copy.deepcopy(desc)
    rigid = copy.deepcopy(desc)
    for w in rigid["wheels"]:
        w["bodies"] = {"caster": {"mass": 0.0}, "wheel": {"mass": w["mass"], "axle_inertia": w["rolling_inertia"],
                                                          "yaw_inertia": 0.0},
                       "rotor": {"steering": w["steering_inertia"]}}
        w.pop("steering_inertia")
    return rigid, paper


@pytest.mark.parametrize("n", [2, 3, 4, 7])
def test_rigid_is_paper_where_the_models_coincide(n):
    rng = np.random.default_rng(40 + n)
    rigid_desc, paper_desc = coincident(random_description(rng, n, com=[0.03, -0.02]))
    rigid, paper = build_robot(rigid_desc), build_robot(paper_desc)
    assert (rigid.dynamics, paper.dynamics) == ("rigid", "paper")
    np.testing.assert_array_equal(rigid.wheel_mass, paper.wheel_mass)
    for _ in range(10):
        phi, u, ud = rng.uniform(-np.pi, np.pi, n), rng.normal(size=3), rng.normal(size=3)
        np.testing.assert_allclose(rigid.mass_matrix(phi), paper.mass_matrix(phi), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(rigid.bias_wrench(phi, u), paper.bias_wrench(phi, u), rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(rigid.required_wrench(phi, u, ud), paper.required_wrench(phi, u, ud),
                                   rtol=1e-11, atol=1e-11)


def test_rigid_differs_from_paper_on_the_urdf_masses():
    """The issue's point: with the caster's mass on its steering axis the paper's model misses the caster's
    sideways kinetic energy. A sideways twist against a caster rolling along x: the rigid model carries the
    caster's and the wheel's mass sideways, the paper's none of it."""
    rigid = load_robot("docs/paper-4pcw.urdf")
    paper = load_robot("paper-4pcw")
    phi = np.zeros(4)
    Lr, Lp = rigid.mass_matrix(phi), paper.mass_matrix(phi)
    # v_y with casters along x: phi_dot = v_y / b, rho_dot = 0; paper: I_s (v_y / b)^2 per wheel + platform
    assert Lp[1, 1] == pytest.approx(52.0 + 4 * 0.01 / 0.046**2)
    # rigid: platform + 4 x (3.4 kg caster on the axis + 1.6 kg wheel: the wheel centre stands still) + yaw
    assert Lr[1, 1] == pytest.approx(52.0 + 4 * (3.4 + (0.0056144 + 0.001) / 0.046**2))


def test_description_carries_bodies_and_dynamics():
    robot, desc = rigid_robot(5, 3)
    full = robot.to_description()
    assert full["dynamics"] == "rigid"
    assert full["wheels"][1]["bodies"] == robot.bodies.wheel(1)
    assert full["wheels"][1]["mass"] == pytest.approx(sum(desc["wheels"][1]["bodies"][k]["mass"]
                                                          for k in ("caster", "wheel")))
    again = build_robot(full)
    phi = np.array([0.3, -1.0, 2.0])
    np.testing.assert_array_equal(again.mass_matrix(phi), robot.mass_matrix(phi))
    paper = build_robot({**full, "dynamics": "paper"})
    assert paper.dynamics == "paper" and paper.bodies is not None


def test_wheel_inertias_default_to_a_disc():
    robot, desc = rigid_robot(6, 3)
    desc["wheels"][0]["bodies"]["wheel"] = {"mass": 2.0}
    b = build_robot(desc).to_description()["wheels"][0]["bodies"]["wheel"]
    r = desc["wheels"][0]["radius"]
    assert b == {"mass": 2.0, "axle_inertia": pytest.approx(0.5 * 2.0 * r * r),
                 "yaw_inertia": pytest.approx(0.25 * 2.0 * r * r)}


@pytest.mark.parametrize("change, field", [
    (lambda d: d["wheels"][2]["bodies"]["caster"].update(mass=-1.0), "wheels[2].bodies.caster.mass"),
    (lambda d: d["wheels"][1]["bodies"]["wheel"].update(axle_inertia=float("nan")),
     "wheels[1].bodies.wheel.axle_inertia"),
    (lambda d: d["wheels"][0]["bodies"]["caster"].update(com=[0.1]), "wheels[0].bodies.caster.com"),
    (lambda d: d["wheels"][0]["bodies"]["caster"].update(com=[0.1, "x"]), "wheels[0].bodies.caster.com[1]"),
    (lambda d: d["wheels"][0]["bodies"].update(motor={}), "wheels[0].bodies.motor"),
    (lambda d: d["wheels"][0]["bodies"]["rotor"].update(spin=1.0), "wheels[0].bodies.rotor.spin"),
    (lambda d: d["wheels"][2].update(bodies=[1, 2]), "wheels[2].bodies"),
    (lambda d: d["wheels"][1].update(mass=100.0), "wheels[1].mass"),
    (lambda d: d.update(dynamics="newton"), "dynamics"),
    (lambda d: d["wheels"][2].pop("bodies") and d.update(dynamics="rigid"), "wheels[2].bodies"),
])
def test_bad_bodies_name_the_field(change, field):
    _, desc = rigid_robot(7, 3)
    change(desc)
    with pytest.raises(AllocationInputError) as e:
        build_robot(desc)
    assert e.value.field == field


def test_default_dynamics():
    _, desc = rigid_robot(8, 3)
    assert build_robot(desc).dynamics == "rigid"
    desc["wheels"][0].pop("bodies")  # one wheel without bodies: the paper's model
    assert build_robot(desc).dynamics == "paper"
    assert load_robot("paper-4pcw").dynamics == "paper"
    assert load_robot("docs/paper-4pcw.urdf").dynamics == "rigid"


def test_rigid_preset_is_the_urdf():
    preset, urdf = load_robot("paper-4pcw-rigid"), load_robot("docs/paper-4pcw.urdf")
    assert preset.dynamics == urdf.dynamics == "rigid"
    rng = np.random.default_rng(3)
    for _ in range(5):
        phi, u = rng.uniform(-np.pi, np.pi, 4), rng.normal(size=3)
        np.testing.assert_allclose(preset.mass_matrix(phi), urdf.mass_matrix(phi), rtol=1e-12)
        np.testing.assert_allclose(preset.bias_wrench(phi, u), urdf.bias_wrench(phi, u), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(preset.joint_mass, load_robot("paper-4pcw").joint_mass, rtol=1e-12)
