"""pcw-allocator: energy-optimal torque allocation for robots with powered caster wheels.

The model (kinematics, dynamics, energy, robot, criteria) and the allocation interface: `Allocator` (build
once, step every control tick), `allocate()` (one shot), the problem and result types, one error tree.
"""

from .backends import backend_specs, installed_backends
from .batch import BatchResult
from .criteria import CRITERIA, Criterion, CriterionInfo
from .errors import (
    AllocationInputError,
    AllocatorError,
    BackendFailure,
    RobotDescriptionError,
    TimeLimitReached,
    UnknownBackendError,
    UnsupportedCriterionError,
)
from .interface import Allocator, allocate, build_problem, make_options, solve_with, warm_up
from .presets import PRESETS
from .problem import STARTS, AllocationProblem, AllocationResult, Options, Solution
from .robot import Robot, load_robot


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("pcw-allocator")
    except PackageNotFoundError:  # run from a source tree that was never installed
        return "0+unknown"


__all__ = [
    "Allocator", "BatchResult", "allocate", "load_robot", "build_problem", "make_options", "solve_with", "warm_up",
    "Robot", "AllocationProblem", "AllocationResult", "Options", "Solution", "Criterion", "CriterionInfo",
    "CRITERIA", "STARTS", "PRESETS", "backend_specs", "installed_backends",
    "AllocatorError", "AllocationInputError", "BackendFailure", "TimeLimitReached",
    "RobotDescriptionError", "UnknownBackendError", "UnsupportedCriterionError",
]
__version__ = _version()  # one place: the package metadata (pyproject.toml's version), for /healthz and OpenAPI
