"""The compiled control step of `dual` (solvers/dual_step.py, issue 29 item 2) against facts computed without it:
the outside reference (studies/reference.py: the spec's criteria typed into cvxpy), Eq. 4 and Eq. 33 written out
here in numpy, and the Python function numba compiles."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from allocator import AllocationInputError, AllocationResult, Allocator, load_robot
from allocator import interface as interface_module
from allocator.presets import PAPER_4PCW
from allocator.problem import result_fields
from allocator.validation import state_row
from robotgen import random_case, random_description
from solvers import dual_step as S
from solvers.compiled import COMPILED
from studies import reference

CASES = [("energy", 0.01), ("energy", 0.0), ("min_norm", 0.01), ("feasible_zone", 0.01), ("energy_zone", 0.01)]


def eq4(robot, phi):
    """C of Eq. 4, typed from docs/model.md: rows (c, s, x s - y c) / r and (-s, c, x c + y s) / b - (0, 0, 1)."""
    c, s = np.cos(phi), np.sin(phi)
    x, y, r, b = robot.x, robot.y, robot.radius, robot.offset
    rows = []
    for i in range(robot.n):
        rows.append([c[i] / r[i], s[i] / r[i], (x[i] * s[i] - y[i] * c[i]) / r[i]])
        rows.append([-s[i] / b[i], c[i] / b[i], (x[i] * c[i] + y[i] * s[i]) / b[i] - 1.0])
    return np.array(rows)


@pytest.fixture
def compiled_only(monkeypatch):
    """Fail when a step leaves the compiled path (the Python path is interface.run)."""
    def refuse(*args, **kwargs):
        raise AssertionError("the step went through the Python path")
    monkeypatch.setattr(interface_module, "run", refuse)


def _reference(robot, C, F, lower, upper, qd, criterion, delta):
    return reference.solve(reference.Step(C, F, lower, upper, qd, robot.kappa_a, robot.kappa_b, criterion, delta))


@pytest.mark.parametrize("criterion,delta", CASES)
def test_the_compiled_step_meets_the_outside_reference(criterion, delta, compiled_only):
    """Random robots and reachable states, each step warm from the one before: the compiled step's objective is
    the reference's optimum (cvxpy, Clarabel) within 1e-6, never below it by more, the torques inside the limits,
    the wrench met; the result's objective and power are the spec's formulas at the torques."""
    checked = 0
    for seed in range(6):
        robot = load_robot(random_description(np.random.default_rng(seed), 3 + seed % 4))
        alloc = Allocator(robot, criterion, "dual", delta=delta)
        for k in range(4):
            phi, F, qd = random_case(100 * seed + k, robot, scale=0.3)
            res = alloc.step(phi, F, qd)
            C = eq4(robot, phi)
            lo, up = robot.static_limits
            ref = _reference(robot, C, F, lo, up, qd, criterion, delta)
            assert ref.reachable
            assert res.status == "optimal" and res.certified
            assert np.all(res.torques >= lo) and np.all(res.torques <= up)
            assert np.abs(C.T @ res.torques - F).max() <= 1e-9 * (1 + np.abs(F).max())
            h = reference.objective(reference.Step(C, F, lo, up, qd, robot.kappa_a, robot.kappa_b, criterion, delta),
                                    res.torques)
            assert res.objective == pytest.approx(h, rel=1e-9, abs=1e-9)
            assert h <= ref.objective + 1e-6 * (1 + abs(ref.objective))
            assert ref.objective <= h + 1e-5 * (1 + abs(h))  # the reference's solver tolerance
            tau = res.torques
            out = float(np.maximum(tau * qd, 0).sum())
            loss = float((robot.kappa_a * np.abs(tau) + robot.kappa_b * tau ** 2).sum())
            assert res.power.output == pytest.approx(out, abs=1e-12) and res.power.loss == pytest.approx(loss)
            checked += 1
    assert checked == 24


def test_failed_joints_and_velocity_dependent_traction_are_in_the_compiled_step(compiled_only):
    """The paper robot with viscous traction (Eq. 33 at the joint speeds, written out here) and two failed motors:
    the result's limits are Eq. 33's with the failed joints at 0, their torques 0, and the optimum the
    reference's for that box."""
    desc = copy.deepcopy(PAPER_4PCW)
    desc["traction"] = dict(desc["traction"], viscous=0.8)
    robot = load_robot(desc)
    assert robot.limits_depend_on_velocity
    failed = (1, 6)
    alloc = Allocator(robot, "energy", "dual", failed_joints=failed)
    rng = np.random.default_rng(3)
    for _ in range(8):
        phi = rng.uniform(-np.pi, np.pi, 4)
        qd = rng.normal(size=8) * 4
        F = rng.normal(size=3) * [8, 8, 2]
        res = alloc.step(phi, F, qd)
        N = np.repeat(robot.normal_force, 2)
        traction = N * (robot.traction_coulomb + 0.8 * robot.lever * np.abs(qd)) * robot.lever
        upper = np.minimum(robot.motor_limit, traction)
        lower = -upper
        lower[list(failed)] = upper[list(failed)] = 0.0
        np.testing.assert_allclose(res.upper, upper, rtol=1e-14)
        np.testing.assert_allclose(res.lower, lower, rtol=1e-14)
        assert res.fixed_joints == failed and not res.torques[list(failed)].any()
        assert np.all(res.torques >= lower) and np.all(res.torques <= upper)
        ref = _reference(robot, eq4(robot, phi), F, lower, upper, qd, "energy", 0.01)
        assert res.objective == pytest.approx(ref.objective, rel=1e-5, abs=1e-6)


def test_a_wrench_beyond_reach_is_answered_by_the_saturation_step():
    """The compiled step leaves it to the Python path: saturated, the unallocated wrench F - C^T tau, in limits."""
    robot = load_robot("paper-4pcw")
    alloc = Allocator(robot, "energy", "dual")
    phi, F = np.zeros(4), np.array([500.0, 0.0, 0.0])
    res = alloc.step(phi, F)
    assert res.status == "saturated"
    np.testing.assert_allclose(res.unallocated_wrench, F - eq4(robot, phi).T @ res.torques, atol=1e-9)
    lo, up = robot.static_limits
    assert np.all(res.torques >= lo) and np.all(res.torques <= up)
    again = alloc.step(phi, np.array([5.0, 0.0, 0.0]))  # and the next step is the compiled one's again
    assert again.status == "optimal" and again.certified


WARMED = """
import json
from allocator import warm_up
from solvers import dual_kernel as K, dual_step as S
warm_up()
print(json.dumps({"control_steps": len(S.control_steps.signatures), "dual_solve": len(K.dual_solve.signatures)}))
"""


@pytest.mark.skipif(not COMPILED, reason="the kernels run as Python (PCW_NO_COMPILE or no numba)")
def test_the_warm_up_compiles_the_saturation_path_too():
    """A service's first request beyond reach after a fresh install waited ~15 s for numba to compile the path
    the compiled step hands it to (the dual's own kernel entry, dual_solve), past the request's 10 s deadline
    (503): the warm-up ran steps within reach only. In a fresh interpreter (nothing else has called the
    kernels), warm_up leaves both entries compiled (or loaded from numba's cache)."""
    done = subprocess.run([sys.executable, "-c", WARMED], capture_output=True, text=True, timeout=600,
                          env={**os.environ, "PYTHONWARNINGS": "ignore"})
    assert done.returncode == 0, done.stderr[-2000:]
    entries = json.loads(done.stdout.strip().splitlines()[-1])
    assert entries == {"control_steps": 1, "dual_solve": 1}


@pytest.mark.parametrize("field,kwargs", [
    ("steering", dict(steering=[0.0, math.nan, 0.0, 0.0], wrench=[1.0, 0, 0])),
    ("wrench[2]", dict(steering=[0.0] * 4, wrench=[1.0, 0, 2e6])),
    ("joint_velocity", dict(steering=[0.0] * 4, wrench=[1.0, 0, 0], joint_velocity=[math.inf] + [0.0] * 7)),
    ("steering", dict(steering=[0.0] * 3, wrench=[1.0, 0, 0])),
])
def test_bad_state_is_refused_naming_the_field(field, kwargs):
    alloc = Allocator("paper-4pcw", "energy", "dual")
    with pytest.raises(AllocationInputError) as e:
        alloc.step(**kwargs)
    assert e.value.field == field


def test_the_compiled_step_is_the_python_function_it_compiles():
    """control_steps compiled and as Python (numba's py_func): the same outputs, up to rounding."""
    robot = load_robot("paper-4pcw")
    alloc = Allocator(robot, "energy_zone", "dual")
    step = alloc._compiled
    phi, F, qd = random_case(5, robot, scale=0.3)
    outs = []
    for fn in (S.control_steps, S.control_steps.py_func):
        m = robot.m
        C, lo, up, tau = np.empty((1, m, 3)), np.empty((1, m)), np.empty((1, m)), np.empty((1, m))
        flags, out, codes = np.empty((1, m), dtype=np.int8), np.empty((1, S.OUT)), np.empty(1, dtype=np.int64)
        fn(robot.geometry, step.model, step.params, np.concatenate([phi, F, qd])[None], True, False,
           np.zeros((1, 3)), False, C, lo, up, tau, flags, out, codes)
        outs.append((codes[0], tau, out, flags))
    assert outs[0][0] == outs[1][0] == S.CERTIFIED
    np.testing.assert_allclose(outs[0][1], outs[1][1], atol=1e-12)
    np.testing.assert_allclose(outs[0][2], outs[1][2], rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(outs[0][3], outs[1][3])


def _fields_of(result):
    return {f.name: getattr(result, f.name) for f in dataclasses.fields(result)}


def test_a_certified_result_holds_what_the_dataclass_init_would():
    """AllocationResult.of (the compiled step's construction): every field what __init__ gives from the same values,
    the defaults where none is given; result_fields refuses a name that is no field, or a required one missing."""
    alloc = Allocator("paper-4pcw", "energy", "dual")
    res = alloc.step([0.1, 0.2, 0.3, 0.4], [10.0, 2.0, 1.0], [0.5] * 8)
    assert res.certified and res.backend == "dual"
    built = AllocationResult(**_fields_of(res))
    assert vars(built).keys() == vars(res).keys() - {"objective", "power"}  # the cached properties read
    for name, value in _fields_of(built).items():
        mine = getattr(res, name)
        assert type(mine) is type(value) and (mine is value or np.array_equal(mine, value)), name
    assert res.objective == built.objective and res.power == built.power
    with pytest.raises(TypeError, match="unknown"):
        result_fields("torques", "iterations", "wrench_residual", "solve_time_ms", status="optimal",
                      criterion="energy", backend="dual", torque=1)
    with pytest.raises(TypeError, match="missing"):
        result_fields(status="optimal")


@pytest.mark.parametrize("backend", ["dual", "osqp"])
def test_a_result_keeps_none_of_the_callers_arrays(backend):
    """A control loop that writes each tick's state into the same arrays: a result's lazily computed fields (its
    optimality) are those of its own step (they read the joint velocities after the step: a defect, the caller's
    array was kept), for the compiled step (dual) and the Python path (osqp) alike."""
    robot = load_robot("paper-4pcw")
    phi, F, qd = random_case(11, robot, scale=0.3)
    fresh = Allocator(robot, "energy", backend).step(phi.copy(), F.copy(), qd.copy())
    alloc = Allocator(robot, "energy", backend)
    buffers = phi.copy(), F.copy(), qd.copy()
    res = alloc.step(*buffers)
    for b in buffers:
        b[:] = 3.0
    assert res.optimality == fresh.optimality
    np.testing.assert_array_equal(res.torques, fresh.torques)


def test_the_next_step_overwrites_nothing_a_result_holds():
    """The compiled step's workspace is reused from step to step: a result's torques, limits (velocity-dependent:
    the step's own) and lazily computed optimality are the same after the next steps as before them."""
    desc = copy.deepcopy(PAPER_4PCW)
    desc["traction"] = dict(desc["traction"], viscous=0.8)
    robot = load_robot(desc)
    alloc = Allocator(robot, "energy", "dual")
    first = alloc.step(*random_case(1, robot, scale=0.3))
    kept = first.torques.copy(), first.lower.copy(), first.upper.copy()
    reference = Allocator(robot, "energy", "dual").step(*random_case(1, robot, scale=0.3)).optimality
    for seed in range(2, 6):
        assert alloc.step(*random_case(seed, robot, scale=0.3)).certified
    for held, before in zip((first.torques, first.lower, first.upper), kept):
        np.testing.assert_array_equal(held, before)
    assert first.optimality == reference


def test_a_state_row_is_the_three_vectors_end_to_end_or_none():
    """state_row (the compiled step's one conversion of the state): lists, tuples and arrays of the lengths end to end
    as a new float array; anything that is not three such vectors is None (the Python path then names the field)."""
    qd = np.arange(8.0)
    row = state_row([0, 1, 2, 3], (1.5, 2.5, 3.5), qd, 4, 8)
    np.testing.assert_array_equal(row, np.r_[0.0, 1, 2, 3, 1.5, 2.5, 3.5, qd])
    assert row.dtype == np.float64 and not np.shares_memory(row, qd)
    for parts in ((np.zeros(4), np.zeros(3), np.zeros(7)), ("abcd", [1, 2, 3], qd), ({0: 1, 1: 2, 2: 3, 3: 4},
                  [1, 2, 3], qd), (np.zeros((4, 1)), np.zeros(3), qd), (np.zeros((4, 2)), np.zeros((3, 2)),
                  np.zeros((8, 2))), (None, [1, 2, 3], qd), ([0, 1, 2, 1j], [1, 2, 3], qd), (0.0, [1, 2, 3], qd),
                  (np.zeros(5), np.zeros(2), qd)):
        assert state_row(*parts, 4, 8) is None, parts
