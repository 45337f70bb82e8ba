"""The optional extras of the package (pyproject's [project.optional-dependencies]) and what each brings, so
that a missing optional dependency is reported with the extra and the command that installs it (the README's
"Extras" table says the same; tests/allocator/test_extras.py checks both against pyproject.toml)."""

from __future__ import annotations

from dataclasses import dataclass

# extra -> the importable top-level packages it brings that the code uses
EXTRAS: dict[str, tuple[str, ...]] = {
    "solvers": ("proxsuite", "quadprog", "piqp", "highspy"),
    "sweep": ("dask", "distributed", "pandas", "pyarrow", "yaml"),
    "bench": ("pyinstrument",),
    "twin": ("mujoco",),
    "codegen": ("cvxpygen",),
}
# qpsolvers' solver names -> the package that provides them
QPSOLVERS_PACKAGES = {"proxqp": "proxsuite", "highs": "highspy", "quadprog": "quadprog", "piqp": "piqp",
                      "daqp": "daqp", "osqp": "osqp", "clarabel": "clarabel", "scs": "scs", "ecos": "ecos",
                      "cvxopt": "cvxopt", "gurobi": "gurobipy", "mosek": "mosek", "qpalm": "qpalm",
                      "qpoases": "qpoases", "qpswift": "qpSWIFT", "hpipm": "hpipm_python", "sip": "sip_python",
                      "qtqp": "qtqp"}


def extra_of(package: str) -> str | None:
    """The extra that brings an importable package (its top-level name), or None."""
    top = package.split(".")[0]
    return next((extra for extra, pkgs in EXTRAS.items() if top in pkgs), None)


@dataclass(frozen=True)
class InstallAdvice:
    """How to get a missing package: the extra that brings it (None when no extra does) and the pip command."""

    package: str
    extra: str | None
    command: str
    clone_command: str | None  # the same from a clone of the repository, with the tested pins


def install_advice(package: str) -> InstallAdvice:
    """The extra of a missing package and the commands that install it (the one place they are written)."""
    extra = extra_of(package)
    if extra is None:
        return InstallAdvice(package, None, f"pip install {package}", None)
    return InstallAdvice(package, extra, f"pip install 'pcw-allocator[{extra}]'",
                         f"pip install -c constraints.txt -e '.[{extra}]'")


def install_hint(package: str) -> str:
    """How to get a missing package: its extra and the pip command, or the package itself when no extra has it."""
    advice = install_advice(package)
    if advice.extra is None:
        return f"it is in no extra of pcw-allocator: {advice.command}"
    return f"it comes with the [{advice.extra}] extra: {advice.command} (in a clone: {advice.clone_command})"


def missing_message(package: str, needed_for: str) -> str:
    """One sentence for a missing optional dependency."""
    return f"{needed_for} needs the package {package!r}, not installed here; {install_hint(package)}"
