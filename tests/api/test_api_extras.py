"""Installs match the docs (issue 28, item 3): the extras table of allocator/extras.py, pyproject.toml and the
README agree; a missing optional dependency is an error naming the extra and the install command in the
library, in the CLI (one line, exit code 2, no traceback) and over HTTP (422 naming the backend and the extra).

A package is made missing the way Python itself knows it: `sys.modules[name] = None` before anything imports
it (importlib.util.find_spec then says None and `import` raises ModuleNotFoundError), set by a
sitecustomize.py on PYTHONPATH in a fresh interpreter (a real uvicorn server for the HTTP case)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from allocator.extras import EXTRAS, extra_of, missing_message

ROOT = Path(__file__).resolve().parents[2]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
# distribution names whose import name differs
IMPORT_NAMES = {"pyyaml": ("yaml",), "dask[distributed]": ("dask", "distributed")}


def _requirement_imports(reqs: list[str]) -> set[str]:
    names = set()
    for r in reqs:
        name = re.split(r"[<>=!~;\s]", r, maxsplit=1)[0].lower()
        if name.startswith("pcw-allocator"):
            continue
        names.update(IMPORT_NAMES.get(name, (name.split("[")[0],)))
    return names


def test_extras_table_matches_pyproject_and_readme():
    optional = PYPROJECT["project"]["optional-dependencies"]
    for extra, packages in EXTRAS.items():
        assert set(packages) == _requirement_imports(optional[extra]), extra
    readme = (ROOT / "README.md").read_text()
    for extra in optional:
        assert f"| `{extra}` |" in readme, f"README's extras table lacks {extra}"


def test_what_the_readme_recommends_for_control_loops_is_in_the_base_install():
    base = _requirement_imports(PYPROJECT["project"]["dependencies"])
    assert "daqp" in base and extra_of("daqp") is None


def test_message_names_extra_and_command():
    msg = missing_message("pandas", "pcw-allocator sweep")
    assert "[sweep]" in msg and "pip install 'pcw-allocator[sweep]'" in msg and "'pandas'" in msg


def _blocker(tmp_path: Path, *packages: str) -> dict:
    d = tmp_path / "block"
    d.mkdir(exist_ok=True)
    (d / "sitecustomize.py").write_text("import sys\n" + "".join(f"sys.modules[{p!r}] = None\n" for p in packages))
    return {"PYTHONPATH": os.pathsep.join([str(d), str(ROOT)])}


def _python(tmp_path, code: str, *packages: str) -> subprocess.CompletedProcess:
    env = {**os.environ, **_blocker(tmp_path, *packages)}
    return subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=300)


def test_library_names_the_extra_of_a_missing_backend(tmp_path):
    code = ("from allocator import allocate\nfrom allocator.errors import AllocationInputError\n"
            "try:\n    allocate('paper-4pcw', steering=[0.1] * 4, wrench=[1, 0, 0], backend='qpsolvers:piqp')\n"
            "except AllocationInputError as e:\n    print('FIELD', e.field)\n    print('MSG', e)\n")
    p = _python(tmp_path, code, "piqp")
    assert p.returncode == 0, p.stderr
    assert "FIELD backend" in p.stdout
    assert "'piqp'" in p.stdout and "[solvers]" in p.stdout and "pip install 'pcw-allocator[solvers]'" in p.stdout


def test_cli_names_the_extra_without_a_traceback(tmp_path):
    code = ("import sys\nfrom studies.cli import main\n"
            f"sys.exit(main(['sweep', {str(ROOT / 'docs/sweeps/example.toml')!r}, '--serial', '--no-progress']))")
    p = _python(tmp_path, code, "pandas")
    assert p.returncode == 2, (p.stdout, p.stderr)
    assert "Traceback" not in p.stderr
    line = p.stderr.strip().splitlines()[-1]
    assert line.startswith("pcw-allocator sweep: error:") and "[sweep]" in line and "pip install" in line


def test_http_422_names_the_backend_and_the_extra(start_server, tmp_path):
    s = start_server(_blocker(tmp_path, "piqp"))
    with s.client() as c:
        r = c.post("/v1/allocate", json={"robot": "paper-4pcw", "state": {"steering": [0.1] * 4},
                                         "wrench": [1.0, 0.0, 0.0], "backend": "qpsolvers:piqp"})
        assert r.status_code == 422, r.text
        text = r.text
        assert "qpsolvers:piqp" in text and "[solvers]" in text and "pip install" in text
        listed = {b["name"]: b for b in c.get("/v1/backends").json()["backends"]}
    piqp = listed["qpsolvers:piqp"]
    assert piqp["installed"] is False
    # GET /v1/backends says what the 422 says: the package, its extra and the same pip command
    assert piqp["missing"] == {"package": "piqp", "extra": "solvers", "install": "pip install 'pcw-allocator[solvers]'"}
    assert piqp["missing"]["install"] in text
    assert all(b["missing"] is None for b in listed.values() if b["installed"])


def test_backends_list_names_the_package_of_a_backend_no_extra_brings(client):
    """qpsolvers knows solvers that no extra of ours installs (cvxopt here): the pip command of the package."""
    import importlib.util

    if importlib.util.find_spec("cvxopt") is not None:
        pytest.skip("cvxopt is installed here")
    cvxopt = {b["name"]: b for b in client.get("/v1/backends").json()["backends"]}["qpsolvers:cvxopt"]
    assert cvxopt["installed"] is False
    assert cvxopt["missing"] == {"package": "cvxopt", "extra": None, "install": "pip install cvxopt"}


@pytest.mark.parametrize("package,extra", [("mujoco", "twin"), ("pyinstrument", "bench"), ("dask.distributed",
                                                                                           "sweep")])
def test_extra_of(package, extra):
    assert extra_of(package) == extra


def test_version_comes_from_the_package_metadata(client):
    """/healthz and the OpenAPI document say the installed package's version (pyproject.toml), not a copy."""
    from importlib.metadata import version

    v = version("pcw-allocator")
    assert v == PYPROJECT["project"]["version"]
    assert client.get("/healthz").json()["version"] == v
    assert client.get("/openapi.json").json()["info"]["version"] == v
