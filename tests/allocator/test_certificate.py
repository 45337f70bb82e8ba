"""The optimality certificate (allocator/certificate.py) and the defects of issue 26, each against the outside
reference (studies/reference.py: the spec's criteria typed into cvxpy, solved by Clarabel; no code shared with
allocator/ or solvers/ but the robot's C and limits)."""

from __future__ import annotations

import functools
import json
import pathlib
import warnings

import numpy as np
import pytest

from allocator import AllocatorError, allocate, build_problem, load_robot, make_options
from allocator.backends import backend_spec
from allocator.certificate import certificate_tolerance, gap_bound
from allocator.feasibility import wrench_tolerance
from allocator.interface import solve_with
from studies import reference as R
from studies.fuzz_classes import CLASSES, make_case
from studies.fuzz_reference import judge, reference_line, step_of

DATA = json.loads((pathlib.Path(__file__).parent.parent / "data" / "rank_deficient_steps.json").read_text())


def _ref(step: R.Step) -> R.Reference:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return R.solve(step)


def _steps():
    for label, d in DATA.items():
        robot = load_robot(d["robot"])
        C = robot.constraint_matrix(d["steering"])
        lo, up = robot.torque_limits()
        step = R.Step(C, np.array(d["wrench"]), lo, up, C @ np.array(d["twist"]), robot.kappa_a, robot.kappa_b,
                      "energy", 0.01)
        yield label, d, robot, step


@pytest.mark.parametrize("backend", ["osqp", "clarabel", "daqp", "newton"])
def test_nearly_rank_deficient_statics_never_above_the_reference(backend):
    """Three casters within a few centimetres, steered 1e-10 rad off the configuration where their contact
    points meet (cond(C) ~ 1e12), a twist given: the returned energy was up to 3.4 times the optimum
    (osqp, clarabel, daqp agreeing on the wrong answer, labelled optimal; newton another one). Now no "optimal"
    is above the reference's optimum beyond the certificate's tolerance, and each meets the wrench."""
    for label, d, robot, step in _steps():
        ref = _ref(step)
        assert ref.reachable, label
        r = allocate(robot, d["steering"], d["wrench"], twist=d["twist"], backend=backend)
        assert r.status == "optimal"
        h = R.objective(step, r.torques)
        assert h <= ref.objective + certificate_tolerance(ref.objective), (label, h / ref.objective)
        assert np.abs(step.C.T @ r.torques - step.wrench).max() <= wrench_tolerance(step.C, step.wrench, step.lower,
                                                                                     step.upper)
        assert r.certified and r.converged and r.optimality_gap <= certificate_tolerance(r.objective)


class _Recording:
    """A backend that keeps the first Solution it returns (the raw answer the pipeline then post-processes)."""

    def __init__(self, inner):
        self.inner, self.first = inner, None

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def solve(self, problem):
        sol = self.inner.solve(problem)
        if self.first is None:
            self.first = sol
        return sol


def _raw_and_result(case, backend):
    """A backend's raw answer and the pipeline's result of that same solve."""
    robot = load_robot(case.robot)
    problem = build_problem(robot, case.steering, case.wrench, case.joint_velocity, case.criterion,
                            limits=(case.lower, case.upper), options=make_options(delta=case.delta))
    solver = _Recording(backend_spec(backend).create())
    result = solve_with(solver, backend, problem)
    return problem, solver.first, result


@pytest.mark.parametrize("backend", ["osqp", "clarabel", "daqp"])
def test_polish_never_raises_the_criterion_above_the_raw_answer(backend):
    """Property over the corpus's first cases (no failed joint: the raw answer is then the backend's answer to
    the whole problem; the QP criteria): wherever the backend's raw answer, clipped into the limits, meets the
    wrench within its tolerance, the result's criterion is not above it beyond the certificate's tolerance."""
    checked = 0
    for seed in range(0, 72):
        case = make_case(seed)
        if case.failed_joints or case.criterion in ("energy_zone", "feasible_zone"):
            continue
        try:
            problem, raw, result = _raw_and_result(case, backend)
        except AllocatorError:
            continue
        if raw is None or raw.torques is None or result.status != "optimal":
            continue
        tau = np.clip(raw.torques, problem.lower, problem.upper)
        C, F = problem.C, problem.wrench
        if np.abs(C.T @ tau - F).max() > wrench_tolerance(C, F, problem.lower, problem.upper):
            continue
        h_raw = problem.criterion.value(tau)
        assert result.objective <= h_raw + certificate_tolerance(h_raw), (seed, result.objective, h_raw)
        checked += 1
    assert checked >= 20


def test_gap_bound_bounds_the_distance_to_the_reference_optimum():
    """For feasible torques moved off the reference's optimum along the null space of C^T (and clipped), the
    certificate's bound is at least H(tau) - H* (weak duality), and at the optimum itself it is within the
    tolerance."""
    rng = np.random.default_rng(3)
    checked = 0
    for seed in range(2, 200, 6):  # smoothing_zone, narrow_asym, ... : every class but the rank-deficient
        case = make_case(seed)
        if case.kind in ("rank_deficient", "edge") or case.failed_joints:
            continue
        step = step_of(case)
        ref = _ref(step)
        if not ref.reachable:
            continue
        problem = build_problem(load_robot(case.robot), case.steering, case.wrench, case.joint_velocity,
                                case.criterion, limits=(case.lower, case.upper), options=make_options(delta=case.delta))
        crit = problem.criterion
        _, Z = R.particular_and_null_space(step.C, step.wrench)
        for scale in (0.0, 1e-4, 1e-2):
            tau = ref.torques + scale * (Z @ rng.normal(size=Z.shape[1])) * (step.upper - step.lower)
            tau = np.clip(tau, step.lower + 1e-12, step.upper - 1e-12) if crit.barrier else np.clip(tau, step.lower,
                                                                                                   step.upper)
            r = step.wrench - step.C.T @ tau
            excess = R.objective(step, tau) - ref.objective
            for exact in (False, True):  # the control step's fit, and the weighted fit with exact 1-D terms
                bound = gap_bound(crit, step.C, step.lower, step.upper, tau, r, exact_fit=exact)
                assert bound >= excess - 1e-9 * (1 + abs(ref.objective)), (seed, scale, exact, bound, excess)
            checked += 1
    assert checked >= 15


@pytest.mark.parametrize("seed", [160, 184, 256])
@pytest.mark.parametrize("backend", ["newton", "gpm", "daqp"])
def test_wrench_at_the_edge_of_the_reach_is_answered(seed, backend):
    """Wrenches 1e-6 inside (or, within the wrench tolerance, outside) the reachable set: every backend raised
    BackendFailure ("found no torques meeting the wrench ... but the wrench is reachable"). Now each answers,
    within the limits and meeting the wrench, and no "optimal" is above the reference."""
    case = make_case(seed)
    assert case.kind == "edge"
    line = _allocate_line(case, backend)
    assert line["outcome"] in ("optimal", "saturated"), line
    ref = reference_line(case)
    assert judge(case, step_of(case), ref, line) in ([], ["unconverged"]), line


def _allocate_line(case, backend, time_limit=None):
    from studies.fuzz_reference import run_line
    return run_line(case, backend, time_limit=time_limit)


@pytest.mark.parametrize("seed", [21, 27])
def test_clarabel_insufficient_progress_is_recovered(seed):
    """Barrier criteria on narrow, asymmetric limits: Clarabel stopped with InsufficientProgress
    (BackendFailure). Now another method answers, within the limits and on the wrench."""
    case = make_case(seed)
    line = _allocate_line(case, "clarabel", time_limit=2.0)
    assert line["outcome"] in ("optimal", "saturated"), line
    step = step_of(case)
    tau = np.array(line["torques"])
    assert np.all(tau >= step.lower) and np.all(tau <= step.upper)
    assert np.isfinite(R.objective(step, tau))


def test_osqp_iteration_cap_is_recovered():
    """The exact energy on narrow limits (corpus seed 9): osqp stopped at its 200,000-iteration cap and the call
    was a BackendFailure. Now the answer comes back (another method's, or osqp's iterate with converged =
    False), never above the reference when it claims to be optimal."""
    case = make_case(9)
    line = _allocate_line(case, "osqp", time_limit=None)
    assert line["outcome"] == "optimal", line
    assert judge(case, step_of(case), reference_line(case), line) in ([], ["unconverged"]), line


@pytest.mark.parametrize("joint", [5, 6, 7])
def test_scs_non_finite_barrier_model_stays_in_the_error_tree(joint):
    """paper-4pcw, every caster steered 0.8 rad, energy_zone, one joint's limits 1.5e-7 wide: the SQP handed
    qpsolvers' SCS a non-finite matrix entry and it raised ValueError("ScsWork allocation error!") (a 500
    over HTTP). Now every backend's data is checked before its solver's call: an answer, or an error of the
    library's tree."""
    robot = load_robot("paper-4pcw")
    lo, up = (np.array(v, dtype=float) for v in robot.torque_limits())
    lo[joint], up[joint] = 0.3, 0.3 + 1.5e-7
    for wrench in ([20.0, -10.0, 3.0], [0.0, 0.0, 0.0], [50.0, 30.0, 5.0]):
        try:
            r = allocate(robot, [0.8] * 4, wrench, criterion="energy_zone", backend="qpsolvers:scs", limits=(lo, up))
        except AllocatorError:
            continue
        assert np.all(r.torques >= lo) and np.all(r.torques <= up)


def test_ci_sample_of_every_fuzz_class_against_the_reference():
    """A seeded sample of each class of studies/fuzz_classes.py through the quick backends, judged against
    the outside reference: no false optimal, no torque outside the limits, nothing escaping the error tree,
    no BackendFailure where the reference decides."""
    bad = []
    for seed in range(36, 48):  # two cases of each class, every configuration over the sample
        case = make_case(seed)
        ref = reference_line(case)
        step = step_of(case)
        for backend in ("osqp", "clarabel", "daqp", "newton"):
            line = _allocate_line(case, backend, time_limit=None)
            verdicts = [v for v in judge(case, step, ref, line) if v not in ("unsupported", "unconverged",
                                                                               "false_saturated")]
            if verdicts:
                bad.append((seed, case.kind, backend, verdicts, line.get("detail") or line.get("message")))
    assert {make_case(s).kind for s in range(36, 48)} == set(CLASSES)
    assert bad == []


@functools.cache
def _agreement_case(label):
    from studies import agreement as A
    return next(c for c in A.corpus() if c.label == label)


def test_an_answer_below_the_optimum_by_the_wrench_tolerance_is_certified():
    """feasible_zone on the agreement corpus's random#8 n=3 at 0.999 of the reach: daqp's answer meets the wrench
    to 4.2e-7 (within its tolerance) and is 5.7e-4 below the optimum (H = 355) by using it; the certificate
    charged |lam^T r| = 5.7e-4 against a tolerance of 3.6e-4 and refused it (the agreement suite's one known
    uncertified case). The wrench term is signed now: certified, and not above the outside reference."""
    from studies import agreement as A
    case = _agreement_case("random#8 n=3 frac=0.999")
    out = A.run_case(backend_spec("daqp").create(), "daqp", case, "feasible_zone", None)
    assert out.status == "optimal" and out.converged, out.message
    ref = _ref(out.step)
    assert ref.reachable
    h = R.objective(out.step, out.torques)
    assert h <= ref.objective + certificate_tolerance(ref.objective)
    assert np.abs(out.step.wrench - out.step.C.T @ out.torques).max() <= wrench_tolerance(
        out.step.C, out.step.wrench, out.step.lower, out.step.upper)


def test_a_barrier_answer_near_its_limits_is_certified():
    """The same case on clarabel: its answer is within 3.3e-8 N m and 5e-8 (of 355) of the reference's optimum,
    three joints 2e-3 N m from a limit, where the barrier's curvature is ~1e7 times its value at the box's
    centre (the floor the bound used): the bound was 3.1 against a tolerance of 3.6e-4. The exact 1-D terms
    and the curvature-weighted multiplier bound it below the tolerance."""
    from studies import agreement as A
    case = _agreement_case("random#8 n=3 frac=0.999")
    out = A.run_case(backend_spec("clarabel").create(), "clarabel", case, "feasible_zone", None)
    assert out.status == "optimal" and out.converged, out.message
    ref = _ref(out.step)
    assert abs(R.objective(out.step, out.torques) - ref.objective) <= certificate_tolerance(ref.objective)


def test_the_reference_resolution_on_nearly_rank_deficient_statics():
    """Corpus seed 996 (feasible_zone, cond(C) = 3e12): gpm's answer (residual 3e-14) was judged a false optimal,
    2.7e-6 (relative) above the reference's, whose own torques meet the wrench to 1.4e-13 only: with a
    multiplier of 6.5e8, that residual is worth 9e-5 of H, so the exact wrench's optimum is not known better
    than that. The reference states its resolution and the judge counts it; a real excess (1e-3 of H) is still
    a false optimal there, and elsewhere the resolution is at rounding level."""
    case = make_case(996)
    step = step_of(case)
    ref = reference_line(case)
    assert ref["resolution"] > 1e-6 * abs(ref["objective"])
    line = _allocate_line(case, "gpm")
    assert judge(case, step, ref, line) == []
    worse = dict(line, torques=list(ref["torques"]))
    worse_ref = dict(ref, objective=ref["objective"] * (1 - 1e-3))
    assert judge(case, step, worse_ref, worse) == ["false_optimal"]
    for seed in (7, 13, 25, 44):  # failed_fast, smoothing_zone: well-conditioned statics
        r = reference_line(make_case(seed))
        assert r["resolution"] <= 1e-12 * (1 + abs(r["objective"])), (seed, r["resolution"])


@pytest.mark.parametrize("seed,backend", [(244, "daqp"), (3490, "qpsolvers:piqp"), (3694, "qpsolvers:piqp")])
def test_barrier_criteria_at_the_edge_of_the_reach_answer(seed, backend):
    """Barrier criteria at 1 - 1e-6 of the reach (corpus seeds 244 feasible_zone, 3490 energy_zone delta = 0,
    3694 energy_zone): daqp's and piqp's SQP iterates missed the wrench (by 8x its tolerance) or its QP failed
    ("not found"), and every fallback's too: BackendFailure. Now the best answer comes back within the limits,
    meeting the wrench, never above the reference where it claims to be optimal and converged."""
    case = make_case(seed)
    assert case.kind == "edge"
    line = _allocate_line(case, backend)
    assert line["outcome"] in ("optimal", "saturated"), line
    step = step_of(case)
    tau = np.array(line["torques"])
    assert np.all(tau >= step.lower) and np.all(tau <= step.upper)
    assert np.abs(step.C.T @ tau - step.wrench).max() <= wrench_tolerance(step.C, step.wrench, step.lower, step.upper)
    assert judge(case, step, reference_line(case), line) in ([], ["unconverged"]), line


# the two reports that the class corpus did not reproduce, as targeted corpora (studies/fuzz_targeted.py):
# (corpus, seeds, the backends the issue names)
TARGETED_SAMPLE = [("failed_220", (0, 3, 4, 7), ("newton", "gpm", "clarabel")),
                   ("barrier_nearly_failed", (0, 1, 2), ("daqp", "osqp", "qpsolvers:quadprog", "qpsolvers:piqp"))]


@pytest.mark.parametrize("corpus,seeds,backends", TARGETED_SAMPLE, ids=[t[0] for t in TARGETED_SAMPLE])
def test_ci_sample_of_the_targeted_corpora_against_the_reference(corpus, seeds, backends):
    """"12 % above" (a 5-caster robot, one failed motor, joint velocities up to +-220 rad/s; newton and gpm
    returned optimal 12 % above the convex optimum) and "1.1 % above" (barrier criteria with nearly failed
    joints; daqp, osqp, quadprog, piqp returned optimal, converged up to 1.1 % above): a seeded sample of each,
    every configuration of the corpus met, judged against the outside reference: no false optimal, no torque
    outside the limits, no failure where the reference decides."""
    from studies.fuzz_reference import case_of
    bad = []
    configs = set()
    for seed in seeds:
        case = case_of(corpus, seed)
        configs.add((case.criterion, case.delta))
        ref = reference_line(case, corpus)
        step = step_of(case)
        for backend in backends:
            line = run_line_of(case, backend, corpus)
            verdicts = [v for v in judge(case, step, ref, line) if v not in ("unsupported", "unconverged",
                                                                               "false_saturated")]
            if verdicts:
                bad.append((seed, backend, verdicts, line.get("detail") or line.get("message")))
    assert len(configs) >= 3
    assert bad == []


def run_line_of(case, backend, corpus):
    from studies.fuzz_reference import run_line
    return run_line(case, backend, None, corpus)


def test_a_failure_the_time_limit_left_no_fallback_for_is_a_time_limit():
    """Fuzz-reference seeds 6538 and 10858 (daqp, energy_zone at the edge of reach, time_limit 1 s on a loaded
    machine): the SQP failed after ~1 s and the fallbacks had no time left, and the call raised the SQP's
    BackendFailure ("returned torques that miss the wrench"), which reads as a failure on a problem other
    methods solve (without the limit, clarabel answers them certified). A failure whose recovery the caller's
    time limit cut is TimeLimitReached, saying so; with time left the fallback answers."""
    import time

    from allocator.errors import BackendFailure, TimeLimitReached
    from allocator.interface import build_problem, make_options, run
    from allocator.postprocess import recovered

    robot = load_robot("paper-4pcw")
    failure = BackendFailure("daqp", "returned torques that miss the wrench by 0.000349 (tolerance 0.000257)")
    problem = build_problem(robot, [0.1, 0.2, 0.3, 0.4], [20.0, -10.0, 3.0], None, "energy_zone",
                            options=make_options(time_limit=1.0))
    run_one = functools.partial(run, recover=False)
    with pytest.raises(TimeLimitReached, match="ran out before a fallback could answer") as info:
        recovered("daqp", problem, time.perf_counter() - 5.0, run_one, None, failure)  # the second is long gone
    assert "miss the wrench" in str(info.value) and info.value.__cause__ is failure
    answer = recovered("daqp", problem, time.perf_counter(), run_one, None, failure)
    assert answer.status == "optimal" and answer.certified and "answered by clarabel" in answer.message
