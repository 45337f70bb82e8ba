"""The one error tree of the library (and, mapped by class, of the service).

    AllocatorError
    ├── AllocationInputError (also a ValueError): bad input; `field` names it (robot descriptions, options,
    │                          names, unsupported combinations, per-step state alike)
    └── BackendFailure (also a RuntimeError): a solver failed on valid input
        └── TimeLimitReached: it stopped at options.time_limit without an answer

A bug in our own code is none of these: it propagates as whatever Python raised.
"""

from __future__ import annotations


class AllocatorError(Exception):
    """Base of every error the allocator raises on purpose."""


class AllocationInputError(AllocatorError, ValueError):
    """Bad input; `field` names the offending argument or description entry (e.g. "wheels[2].offset",
    "options.delta", "backend", "steering"), `message` says what is wrong with it."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message

    def __reduce__(self) -> tuple[type, tuple[str, str]]:  # picklable across processes (Dask workers, multiprocessing)
        return (type(self), (self.field, self.message))


class BackendFailure(AllocatorError, RuntimeError):
    """A backend failed on a valid problem (numerical failure, iteration or time cap); names the backend."""

    def __init__(self, backend: str, message: str) -> None:
        super().__init__(f"backend {backend!r} failed: {message}")
        self.backend = backend
        self.message = message
        self.item: int | None = None  # the step of Allocator.step_many that failed

    def __reduce__(self) -> tuple[type, tuple[str, str]]:
        return (type(self), (self.backend, self.message))


class TimeLimitReached(BackendFailure):
    """The backend stopped at options.time_limit before it had an answer (a local method returns its iterate
    instead, with converged = False)."""


# Names of earlier releases, kept so that `except RobotDescriptionError` and the like go on working: they
# are the one input error, not classes of their own.
RobotDescriptionError = AllocationInputError
UnknownBackendError = AllocationInputError
UnsupportedCriterionError = AllocationInputError
