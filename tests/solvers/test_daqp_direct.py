"""The daqp backend (solvers/daqp_.py): DAQP through its own daqp.Model, set up once per structure and updated.

Independent references: Clarabel (interior point; the barrier criteria as second-order cones, no SQP) and OSQP
(ADMM, polished) on the same criteria; a fresh backend for reset(); the backend sending all its data on every
update for the partial updates; closest_wrench (a bounded least squares) for the saturated and infeasible
answers."""

from __future__ import annotations

import numpy as np
import pytest

from allocator import BackendFailure, TimeLimitReached, allocate, build_problem, load_robot
from allocator.backends import backend_spec
from allocator.feasibility import closest_wrench
from allocator.interface import Allocator, solve_with
from allocator.trajectory import trajectory_states
from robotgen import random_case, random_description

pytestmark = pytest.mark.skipif(not backend_spec("daqp").installed, reason="daqp not installed")

CONFIGS = [("energy", 0.01), ("energy", 0.0), ("min_norm", 0.01), ("energy_zone", 0.01), ("feasible_zone", 0.01)]


@pytest.fixture(scope="module")
def paper():
    robot = load_robot("paper-4pcw")
    return robot, trajectory_states(robot, duration=40.0)


def _closest(r, refs) -> float:
    return min(float(np.abs(r.torques - x.torques).max()) for x in refs)


@pytest.mark.parametrize("criterion,delta", CONFIGS)
def test_agrees_with_clarabel_and_osqp_along_the_paper_trajectory(paper, criterion, delta):
    """Warm-started Allocators side by side, the wrench as computed and scaled 20x (near the limits): the daqp
    torques are within 1e-6 N m of the closer of Clarabel and OSQP (measured over the whole trajectory: 4e-8)
    and 2e-5 of both (Clarabel's barrier answers are the loosest: 6e-6 measured), and no reference spends
    less (criterion value) by more than 1e-9 (measured: 4e-12)."""
    robot, st = paper
    alloc = {b: Allocator(robot, criterion, b, delta=delta) for b in ("daqp", "clarabel", "osqp")}
    worst = 0.0
    for k in range(0, len(st.time), 2):
        args = (st.steering[k], (1.0, 20.0)[k % 4 // 2] * st.wrench[k], st.joint_velocity[k])
        r = {b: a.step(*args) for b, a in alloc.items()}
        ours, refs = r["daqp"], (r["clarabel"], r["osqp"])
        assert ours.status == "optimal" and all(x.status == "optimal" for x in refs), k
        worst = max(worst, _closest(ours, refs))
        assert max(float(np.abs(ours.torques - x.torques).max()) for x in refs) <= 2e-5, k
        best = min(x.objective for x in refs)
        assert ours.objective <= best + 1e-9 * (1 + abs(best)), k
    assert worst <= 1e-6


@pytest.mark.parametrize("criterion,delta", [("energy", 0.01), ("energy", 0.0), ("energy_zone", 0.01)])
def test_agrees_on_random_robots_with_failed_joints_and_saturating_wrenches(criterion, delta):
    """Random robots of 2-8 PCWs, some motors failed, wrenches from easy to far beyond reach: the same status as
    Clarabel and OSQP; optimal torques within 1e-6 N m of the closer reference; saturated answers with the
    unallocated wrench of the references and of closest_wrench (a bounded least squares) to 1e-6 (1 + |F|)."""
    rng = np.random.default_rng(4242)
    seen = {"optimal": 0, "saturated": 0}
    for seed in range(24):
        robot = load_robot(random_description(rng, int(rng.integers(2, 9))))
        failed = tuple(sorted(rng.choice(robot.m, size=int(rng.integers(0, 3)), replace=False).tolist()))
        phi, F, qd = random_case(seed, robot, scale=(0.3, 3.0, 100.0, 300.0)[seed % 4])
        kw = dict(criterion=criterion, delta=delta, failed_joints=failed)
        ours = allocate(robot, phi, F, qd, backend="daqp", **kw)
        refs = [allocate(robot, phi, F, qd, backend=b, **kw) for b in ("clarabel", "osqp")]
        assert all(x.status == ours.status for x in refs), seed
        assert all(ours.torques[j] == 0.0 for j in failed)
        seen[ours.status] += 1
        if ours.status == "optimal":
            assert _closest(ours, refs) <= 1e-6, seed
            assert ours.wrench_residual <= 1e-8 * (1 + np.abs(F).max())
        else:
            tol = 1e-6 * (1 + np.abs(F).max())
            for x in refs:
                assert np.abs(ours.unallocated_wrench - x.unallocated_wrench).max() <= tol, seed
            free = np.setdiff1d(np.arange(robot.m), failed)  # the failed motors give exactly 0
            _, missed = closest_wrench(robot.constraint_matrix(phi)[free], F, ours.lower[free], ours.upper[free])
            assert np.abs(ours.unallocated_wrench - missed).max() <= tol, seed
    assert seen["optimal"] >= 5 and seen["saturated"] >= 5, seen


def test_friction_circle_polygons_agree_with_osqp():
    """traction.model = "circle" through the inscribed polygon (the layout's polygon rows as DAQP general rows):
    the same polygon QP as OSQP's, so the same torques (to 1e-6 N m) and statuses."""
    import copy

    from allocator.presets import preset
    d = copy.deepcopy(preset("paper-4pcw"))
    d["traction"] = dict(d["traction"], model="circle", mu=0.6)
    d["platform"] = dict(d["platform"], com_height=0.3)
    robot = load_robot(d)
    rng = np.random.default_rng(15)
    ours, ref = Allocator(robot, "energy", "daqp"), Allocator(robot, "energy", "osqp")
    for k in range(12):
        phi, qd = rng.uniform(-np.pi, np.pi, 4), rng.normal(size=8) * 2.0
        scale = [20.0, 120.0, 250.0, 500.0][k % 4]
        F = rng.normal(size=3) * np.array([scale, scale, 0.2 * scale])
        a, b = ours.step(phi, F, qd), ref.step(phi, F, qd)
        assert a.status == b.status and a.traction_model == "polygon"
        assert np.abs(a.torques - b.torques).max() <= 1e-6, k


@pytest.mark.parametrize("criterion,delta", CONFIGS)
def test_reset_answers_as_a_fresh_backend_bit_for_bit(paper, criterion, delta):
    """reset() drops the Models: the next answer (torques, iterations, status) is a new backend's exactly."""
    robot, st = paper
    alloc = Allocator(robot, criterion, "daqp", delta=delta)
    for k in range(0, 120, 3):
        alloc.step(st.steering[k], 20 * st.wrench[k], st.joint_velocity[k])
    alloc.reset()
    args = (st.steering[150], 20 * st.wrench[150], st.joint_velocity[150])
    a, b = alloc.step(*args), Allocator(robot, criterion, "daqp", delta=delta).step(*args)
    assert np.array_equal(a.torques, b.torques)
    assert (a.status, a.iterations, a.message) == (b.status, b.iterations, b.message)


def test_warm_steps_reach_the_fresh_answers(paper):
    """A warm-started Allocator (working set and iterate of the previous step) answers each step as allocate()
    (a new backend) does, to 1e-8 N m, with fewer DAQP iterations on average."""
    robot, st = paper
    alloc = Allocator(robot, "energy", "daqp")
    warm, cold, worst = [], [], 0.0
    for k in range(0, len(st.time), 4):
        args = (st.steering[k], 20 * st.wrench[k], st.joint_velocity[k])
        a, b = alloc.step(*args), allocate(robot, *args, backend="daqp")
        worst = max(worst, float(np.abs(a.torques - b.torques).max()))
        warm.append(a.iterations)
        cold.append(b.iterations)
    assert worst <= 1e-8
    assert np.mean(warm) < np.mean(cold)


@pytest.mark.parametrize("criterion,delta,sent", [
    ("energy", 0.01, {"H", "f", "A", "bupper", "blower"}),  # w's curvature c_j / delta follows |qd_j|
    ("energy", 0.0, {"f", "A", "bupper", "blower"}),  # H = diag(2 kappa_b, 0): never sent again
    ("min_norm", 0.01, {"A", "bupper", "blower"}),  # H = 2 diag(weights), f = 0
])
def test_only_what_changed_is_sent_and_the_answers_are_those_of_sending_everything(paper, monkeypatch, criterion,
                                                                                    delta, sent):
    """Along the trajectory each update hands DAQP only the arrays whose data changed (the set-up's constant H
    of min_norm and of the exact energy never again), and the answers are bit for bit those of a backend that
    sends every array on every step."""
    import daqp

    import solvers.daqp_ as D

    calls: dict = {}

    class Spy(daqp.Model):
        def update(self, **changed):
            calls.setdefault(id(self), []).append(set(changed))
            return super().update(**changed)

    class SendAll(D._Workspace):
        def run(self, *args, **kwargs):
            if self.model is not None:
                self.sent = ("",) * 4  # nothing matches: every array is sent
            return super().run(*args, **kwargs)

    class SendAllBackend(D.DAQPBackend):
        def _workspace(self, key, layout):
            if key not in self._workspaces:
                self._workspaces[key] = SendAll(layout, self.settings)
            return super()._workspace(key, layout)

    robot, st = paper
    monkeypatch.setattr(D.daqp, "Model", Spy)
    lean = Allocator(robot, criterion, "daqp", delta=delta)
    full = Allocator(robot, criterion, "daqp", delta=delta)
    full._backend = SendAllBackend()
    for k in range(0, 200, 2):
        args = (st.steering[k], st.wrench[k], st.joint_velocity[k])
        assert np.array_equal(lean.step(*args).torques, full.step(*args).torques), k
    (lean_ws,), (full_ws,) = lean._backend._workspaces.values(), full._backend._workspaces.values()
    assert set().union(*calls[id(lean_ws.model)]) == sent
    assert len(calls[id(full_ws.model)]) == 99
    assert all(c == {"H", "f", "A", "bupper", "blower"} for c in calls[id(full_ws.model)])


def test_exit_flags_become_statuses(paper):
    """DAQP's own failures as Solutions: its iteration limit (exit flag -4) on a feasible problem is "failed"
    (Clarabel solves it), a wrench beyond reach is "infeasible" (-1; closest_wrench misses it), and a set-up DAQP
    refuses (eps_prox = 0 leaves H singular: -5, non-convex) is "failed" with the flag named. The non-convex
    `paper` criterion is refused before DAQP is asked."""
    from solvers.daqp_ import DAQPBackend

    robot, st = paper
    k = 300
    p = build_problem(robot, st.steering[k], 20 * st.wrench[k], st.joint_velocity[k], "energy")
    assert backend_spec("clarabel").create().solve(p).status == "optimal"
    capped = DAQPBackend("daqp", {"iter_limit": 2}).solve(p)
    assert capped.status == "failed" and "iteration limit (exit flag -4)" in capped.message
    assert capped.torques is None
    singular = DAQPBackend("daqp", {"eps_prox": 0.0}).solve(p)
    assert singular.status == "failed" and "non-convex (exit flag -5)" in singular.message
    far = build_problem(robot, st.steering[k], np.array([900.0, -400.0, 60.0]), st.joint_velocity[k], "energy")
    _, missed = closest_wrench(far.C, far.wrench, far.lower, far.upper)
    assert np.abs(missed).max() > 1.0
    out = DAQPBackend().solve(far)
    assert out.status == "infeasible" and "exit flag -1" in out.message
    nonconvex = build_problem(robot, st.steering[k], st.wrench[k], st.joint_velocity[k], "paper")
    refused = DAQPBackend().solve(nonconvex)
    assert refused.status == "failed" and "non-convex" in refused.message
    with pytest.raises(BackendFailure, match="iteration limit"):  # the pipeline without its recovery
        solve_with(DAQPBackend("daqp", {"iter_limit": 2}), "daqp", p)
    # an Allocator recovers (issue 26): another method answers, certified, and the message names the failure
    a = Allocator(robot, "energy", "daqp")
    a._backend = DAQPBackend("daqp", {"iter_limit": 2})
    r = a.step(st.steering[k], 20 * st.wrench[k], st.joint_velocity[k])
    assert r.certified and r.converged and "iteration limit" in r.message and "answered by" in r.message
    ref = backend_spec("clarabel").create().solve(p)
    assert np.abs(r.torques - ref.torques).max() <= 1e-5


def test_time_limit_is_daqps_own_clock():
    """options.time_limit goes to DAQP's time_limit setting, which DAQP reads every 32 iterations (measured):
    a cold solve of an 8-PCW robot needs about 50, so a 1 ns limit stops it (TimeLimitReached); without a limit
    and with a roomy one the answer is the same and Clarabel's."""
    rng = np.random.default_rng(7)
    robot = load_robot(random_description(rng, 8))
    phi, F, qd = random_case(7, robot, scale=3.0)
    with pytest.raises(TimeLimitReached, match="exit flag -7"):
        allocate(robot, phi, F, qd, backend="daqp", time_limit=1e-9)
    free = allocate(robot, phi, F, qd, backend="daqp")
    roomy = allocate(robot, phi, F, qd, backend="daqp", time_limit=30.0)
    ref = allocate(robot, phi, F, qd, backend="clarabel")
    assert free.status == roomy.status == ref.status == "optimal"
    assert np.array_equal(free.torques, roomy.torques)
    assert np.abs(free.torques - ref.torques).max() <= 1e-6


@pytest.mark.parametrize("criterion,delta", [("energy", 0.01), ("energy", 0.0), ("min_norm", 0.01)])
def test_direct_data_are_the_layouts_data_in_daqps_order(paper, criterion, delta):
    """_Form.data, the control step's direct build of DAQP's H, f, A and bounds (C into the dense rows'
    template; the bounds kept in DAQP's order while the layout keeps its rows' bounds), is bit for bit what
    form.A and form.bounds make of the layout's fill, along the trajectory, with a limits override between
    steps (a writable array: nothing kept) and back."""
    import dataclasses

    from solvers.daqp_ import _Form
    from solvers.qp import layout_for

    robot, st = paper
    alloc = Allocator(robot, criterion, "daqp", delta=delta)
    form = None
    for k in range(0, 120, 3):
        p = alloc.problem(st.steering[k], st.wrench[k], st.joint_velocity[k])
        if k % 2:
            lower = p.lower.copy()
            lower[2] = 0.5 * lower[2]
            p = dataclasses.replace(p, lower=lower)
        layout = layout_for(p)
        form = form or _Form(layout)
        Px, f, A, bu, bl = form.data(p)
        Px2, q2, Ax2, l2, u2 = layout.fill(p)
        for a, b in zip((Px, f, A, bu, bl), (Px2, q2, form.A(Ax2)) + form.bounds(l2, u2)):
            assert np.array_equal(a, b), k
        bu[:] = 0.0  # what data hands out is the caller's: the kept bounds are untouched
        assert np.array_equal(form.data(p)[3], form.bounds(l2, u2)[0])
