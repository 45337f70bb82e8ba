"""pcw-allocator: energy-optimal torque allocation for robots with powered caster wheels."""

from .backends import BackendFailure, TimeLimitReached, UnknownBackendError, UnsupportedCriterionError, backend_specs
from .criteria import CRITERIA, Criterion
from .interface import AllocationInputError, allocate, build_problem, make_options, solve_with
from .problem import AllocationProblem, AllocationResult, Options, Solution
from .robot import Robot, RobotDescriptionError, load_robot
from .presets import PRESETS

__all__ = [
    "allocate", "load_robot", "build_problem", "make_options", "solve_with",
    "Robot", "RobotDescriptionError", "AllocationInputError", "AllocationProblem", "AllocationResult",
    "Options", "Solution", "Criterion", "CRITERIA", "PRESETS", "backend_specs",
    "BackendFailure", "TimeLimitReached", "UnknownBackendError", "UnsupportedCriterionError",
]
__version__ = "0.1.0"
