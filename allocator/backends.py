"""The backend protocol and registry. A backend solves an AllocationProblem and returns a Solution.

Backends live in `solvers/`, one module each, and are imported only when first used (so that a robot that
only runs `gpm` never imports cvxpy). Each declares the criteria it solves and whether it solves the exact
(delta = 0) energy; `GET /v1/backends` shows this table.
"""

from __future__ import annotations

import functools
import importlib
import importlib.metadata
import importlib.util
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from .criteria import CRITERIA, criterion_info
from .errors import AllocationInputError, BackendFailure, TimeLimitReached  # noqa: F401 - re-exported
from .extras import QPSOLVERS_PACKAGES, InstallAdvice, install_advice, missing_message
from .problem import AllocationProblem, Solution

ALL_CRITERIA = frozenset(CRITERIA)
CONVEX_CRITERIA = frozenset(n for n, c in CRITERIA.items() if c.convex)
BARRIER_CRITERIA = frozenset(n for n, c in CRITERIA.items() if c.barrier and c.convex)  # solved by SQP on QP solvers


@runtime_checkable
class Backend(Protocol):
    """One solver behind an Allocator. Each Allocator creates its own instance, which may keep solver
    set-ups between steps (it serves one thread at a time)."""

    name: str

    def solve(self, problem: AllocationProblem) -> Solution:
        """Solve the problem; report infeasibility as Solution(status="infeasible"), never raise on it. Only
        the solver's own errors become Solution(status="failed"); anything else is a bug and propagates."""
        ...

    def reset(self) -> None:
        """Forget everything carried over from earlier solves: the next solve answers as a new instance."""
        ...

    # optional: check(criterion: CriterionInfo, options: Options) -> None, the backend's own option checks
    # (raising AllocationInputError naming the field), run once when an Allocator is built


# Where the backends live is not written here: the package that provides them declares them as entry
# points (pyproject.toml), so the model names no module above it. BACKEND_GROUP maps a backend (or a
# family, "qpsolvers") to its factory "module:callable"; FAMILY_GROUP maps a family to the callable that
# lists its members installed here.
BACKEND_GROUP = "pcw_allocator.backends"
FAMILY_GROUP = "pcw_allocator.backend_families"


@functools.cache
def _entry_points(group: str) -> dict:
    return {ep.name: ep for ep in importlib.metadata.entry_points(group=group)}


@dataclass(frozen=True)
class BackendSpec:
    """What the registry knows of a backend before importing it."""

    name: str
    module: str  # module holding the backend (from its entry point; "" when no package provides it)
    factory: str  # callable in that module: factory(name) -> Backend
    criteria: frozenset
    exact: bool  # solves the exact (delta = 0) energy criteria
    requires: tuple  # importable modules the backend needs
    description: str
    # friction circles (traction.model = "circle"): "cone" exact (second-order cones), "interior" exact (the
    # null-space interior path, solvers.circles), "projection" exact (the dual's per-wheel responses within box
    # and circle), "polygon" inscribed polygons, "" not solved
    circle: str = ""
    # the criteria whose solve is an iterative method written in Python, holding the interpreter (the GIL) for
    # its whole run rather than for a call into a solver's compiled code: gpm and newton, the SQP of the barrier
    # criteria on the QP solvers, cvxpy's per-solve canonicalisation. The service runs these solves in worker
    # processes, apart from the event loop and the fast solves (docs/api.md, "CPU-heavy solves")
    python_loop: frozenset = frozenset()
    # the backend's control step is compiled (numba, cached on disk): its first use compiles or loads the kernels,
    # which a service does before it answers (interface.warm_up)
    compiled_step: bool = False

    def runs_python_loop(self, criterion: str) -> bool:
        """Whether solving `criterion` on this backend is a Python loop (python_loop)."""
        return criterion in self.python_loop

    @property
    def installed(self) -> bool:
        return all(importlib.util.find_spec(mod) is not None for mod in self.requires)

    def create(self) -> Backend:
        module = importlib.import_module(self.module)
        return getattr(module, self.factory)(self.name)


def _spec(entry: str, name: str, criteria: frozenset, exact: bool, requires: tuple, description: str,
          circle: str = "", python_loop: frozenset = BARRIER_CRITERIA, compiled_step: bool = False) -> BackendSpec:
    """A spec whose module and factory come from the entry point `entry` of BACKEND_GROUP (python_loop: by
    default the barrier criteria, which a QP solver solves by SQP)."""
    ep = _entry_points(BACKEND_GROUP).get(entry)
    module, _, factory = (ep.value if ep is not None else "").partition(":")
    return BackendSpec(name, module, factory or "create", criteria, exact, requires, description, circle,
                       python_loop & criteria, compiled_step)


# qpsolvers solvers we know of and whether they take the QP as sparse or dense; solvers installed at run
# time but not in this list are offered too.
QPSOLVERS_KNOWN = ("clarabel", "daqp", "highs", "osqp", "piqp", "proxqp", "quadprog", "scs", "cvxopt",
                   "ecos", "gurobi", "hpipm", "mosek", "qpalm", "qpoases", "qpswift", "qtqp", "sip")

def _static_specs() -> tuple:
    return (
        _spec("gpm", "gpm", ALL_CRITERIA, False, ("numpy",),
                    "The paper's gradient projection method (Eqs. 31-40): projected steepest descent in the null "
                    "space of C^T with a line search that stays strictly inside the limits; scaled by a diagonal "
                    "curvature metric by default (options.preconditioner = 'diagonal'; 'none' = the paper's plain "
                    "steepest descent). Friction circles exactly: an interior (log-barrier) path in the null "
                    "space, then the active circles as equalities.", circle="interior", python_loop=ALL_CRITERIA),
        _spec("newton", "newton", ALL_CRITERIA, False, ("numpy",),
                    "Newton's method in the null space of C^T on the smooth criteria, same barrier-safe line "
                    "search as gpm. Friction circles exactly: an interior (log-barrier) path in the null space, "
                    "then the active circles as equalities.", circle="interior", python_loop=ALL_CRITERIA),
        _spec("osqp", "osqp", CONVEX_CRITERIA, True, ("osqp",),
                    "OSQP (ADMM QP solver) through its own API; set up once per structure, updated in place.",
                    circle="polygon"),
        _spec("daqp", "daqp", CONVEX_CRITERIA, True, ("daqp",),
                    "DAQP (dual active-set QP solver) through its own API; one daqp.Model per structure, updated "
                    "in place with the data that changed and warm-started from its working set (barrier "
                    "criteria by SQP).", circle="polygon"),
        _spec("dual", "dual", CONVEX_CRITERIA, True, ("numpy",),
                    "The three-unknown dual method for the separable criteria: per-joint closed forms (or 1-D "
                    "roots for the barriers) of the multiplier lambda of C^T tau = F, a semismooth Newton ascent "
                    "in R^3 warm-started from the previous step's lambda, a Farkas certificate when the wrench is "
                    "out of reach; compiled by numba. Friction circles exactly: each wheel's two torques answer "
                    "their prices within box and circle (a one-dimensional secular equation).",
                    circle="projection", python_loop=frozenset(), compiled_step=True),  # numba's compiled step
        _spec("clarabel", "clarabel", CONVEX_CRITERIA, True, ("clarabel",),
                    "Clarabel (interior-point conic solver) through its own API.", circle="cone",
                    python_loop=frozenset()),  # the barrier criteria as cones, in Clarabel's compiled code
        _spec("cvxpy", "cvxpy", CONVEX_CRITERIA, True, ("cvxpy",),
                    "cvxpy parameterised (DPP) problems cached per structure; underlying solver selectable.",
                    circle="cone", python_loop=ALL_CRITERIA),
    )


@functools.cache
def _qpsolvers_installed() -> tuple:
    """The solvers qpsolvers finds here, as the qpsolvers family's plugin lists them (loaded only if the
    qpsolvers package itself is installed)."""
    ep = _entry_points(FAMILY_GROUP).get("qpsolvers")
    if ep is None or importlib.util.find_spec("qpsolvers") is None:
        return ()
    return tuple(ep.load()())


def _qpsolvers_spec(solver: str) -> BackendSpec:
    return _spec("qpsolvers", f"qpsolvers:{solver}", CONVEX_CRITERIA, True,
                       ("qpsolvers",), f"qpsolvers with the {solver} solver (QP; barrier criteria by SQP).",
                       circle="polygon")


def backend_specs(include_missing: bool = True) -> dict[str, BackendSpec]:
    """All backends by name; with include_missing, also the known ones whose packages are not installed."""
    return dict(_backend_specs(bool(include_missing)))  # a fresh dict: callers may change theirs


@functools.cache
def _backend_specs(include_missing: bool) -> tuple:
    # built once per process (the installed packages do not change while it runs): every allocate()
    # call looks its backend up here, and building the ~20 specs each time cost about 0.05-0.1 ms a call
    specs = {s.name: s for s in _static_specs()}
    installed = set(_qpsolvers_installed())
    names = sorted(set(QPSOLVERS_KNOWN) | installed) if include_missing else sorted(installed)
    for solver in names:
        spec = _qpsolvers_spec(solver)
        specs[spec.name] = spec
    return tuple(specs.items())


def qpsolvers_solver_installed(name: str) -> bool:
    """Whether qpsolvers finds that solver installed here."""
    return name in _qpsolvers_installed()


def backend_spec(name: str) -> BackendSpec:
    """The spec of an installed backend, or UnknownBackendError listing the installed ones."""
    if not isinstance(name, str) or not name:
        raise AllocationInputError("backend", f"must be a backend name, got {name!r}; available backends: "
                                   f"{installed_backends()}")
    specs = backend_specs(include_missing=True)
    spec = specs.get(name)
    if spec is None:
        raise AllocationInputError("backend", f"unknown {name!r}; available backends: {installed_backends()}")
    if not backend_installed(spec):
        raise AllocationInputError("backend", f"{missing_message(_missing_package(spec), f'backend {name!r}')}; "
                                   f"installed backends: {installed_backends()}")
    return spec


def _missing_package(spec: BackendSpec) -> str:
    """The package a backend lacks here (its own, or for qpsolvers:<solver> that solver's)."""
    if spec.name.startswith("qpsolvers:") and importlib.util.find_spec("qpsolvers") is not None:
        solver = spec.name.split(":", 1)[1]
        return QPSOLVERS_PACKAGES.get(solver, solver)
    return next((p for p in spec.requires if importlib.util.find_spec(p) is None), spec.requires[0])


def backend_install_advice(spec: BackendSpec) -> InstallAdvice | None:
    """For a backend not installed here, the package it lacks, the extra that brings it and the pip command
    (what the error on using it says, and GET /v1/backends); None when it is installed."""
    return None if backend_installed(spec) else install_advice(_missing_package(spec))


@functools.cache
def backend_installed(spec: BackendSpec) -> bool:
    """Usable here: its packages and its module are present (and, for qpsolvers, that solver)."""
    if not spec.module or not spec.installed or importlib.util.find_spec(spec.module) is None:
        return False
    if spec.name.startswith("qpsolvers:"):
        return qpsolvers_solver_installed(spec.name.split(":", 1)[1])
    return True


@functools.cache
def _installed_backends() -> tuple:
    return tuple(sorted(n for n, s in backend_specs(include_missing=True).items() if backend_installed(s)))


def installed_backends() -> list[str]:
    """The names of the backends usable here (GET /v1/backends marks the others not installed)."""
    return list(_installed_backends())


def check_supports(spec: BackendSpec, criterion: str, delta: float) -> None:
    """Raise AllocationInputError when the backend cannot solve this criterion at this smoothing."""
    info = criterion_info(criterion)
    installed = [s for n, s in backend_specs(include_missing=False).items() if n in _installed_backends()]
    if criterion not in spec.criteria:
        able = sorted(s.name for s in installed if criterion in s.criteria)
        extra = "" if info.convex else " (it is non-convex: a local method only)"
        raise AllocationInputError("criterion", f"backend {spec.name!r} cannot solve {criterion!r}{extra}; it "
                                   f"solves {sorted(spec.criteria)}; backends that solve {criterion!r}: {able}")
    if delta == 0 and not spec.exact and info.exact_capable:
        able = sorted(s.name for s in installed if s.exact and criterion in s.criteria)
        raise AllocationInputError("options.delta", f"backend {spec.name!r} needs a smooth criterion (delta > 0); "
                                   f"the exact criterion (delta = 0) is solved by {able}")
