"""The optional extras of the package (pyproject's [project.optional-dependencies]) and what each brings, so
that a missing optional dependency is reported with the extra and the command that installs it (the README's
"Extras" table says the same; tests/allocator/test_extras.py checks both against pyproject.toml)."""

from __future__ import annotations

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


def install_hint(package: str) -> str:
    """How to get a missing package: its extra and the pip command, or the package itself when no extra has it."""
    extra = extra_of(package)
    if extra is None:
        return f"it is in no extra of pcw-allocator: pip install {package}"
    return (f"it comes with the [{extra}] extra: pip install 'pcw-allocator[{extra}]' "
            f"(in a clone: pip install -c constraints.txt -e '.[{extra}]')")


def missing_message(package: str, needed_for: str) -> str:
    """One sentence for a missing optional dependency."""
    return f"{needed_for} needs the package {package!r}, not installed here; {install_hint(package)}"
