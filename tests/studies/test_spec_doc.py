"""docs/spec.md is the contract in the repository (issue 28, item 1): its field tables are what
`pcw-allocator spec --update-docs` makes from api/models.py now; no file cites a document the repository
does not have (the old out-of-tree specification's "section N"); every "docs/spec.md section N" exists; every path a
page names exists; every physical (floating-point) field of the OpenAPI schema says its unit."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import pytest

from studies import spec_doc

ROOT = Path(__file__).resolve().parents[2]
SPEC_PAGE = ROOT / "docs" / "spec.md"
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def _tracked_text_files() -> list[Path]:
    try:
        names = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    keep = (".py", ".md", ".toml", ".txt", ".js", ".html", ".css", ".cfg", ".yml", ".yaml")
    return [ROOT / n for n in names.split() if n.endswith(keep) and (ROOT / n).exists()]


def test_generated_tables_are_current():
    text = SPEC_PAGE.read_text()
    assert spec_doc.render(text) == text, "docs/spec.md's tables are stale: run `pcw-allocator spec --update-docs`"


def test_tables_list_every_robot_field():
    """Independent of the generator's walk: every leaf name of the inline robot's JSON schema is in the table."""
    from api.models import InlineRobot

    schema = InlineRobot.model_json_schema()
    names = set(schema["properties"])
    for d in schema.get("$defs", {}).values():
        names |= set(d.get("properties", {}))
    table = spec_doc.table("InlineRobot")
    for name in names:
        assert re.search(rf"`[\w\[\].]*\b{name}`", table), name


def test_no_file_cites_a_document_the_repository_lacks():
    """The old out-of-tree specification (cited by its bare name) is gone: sections are docs/spec.md's, and every
    section number cited exists there."""
    sections = {int(m) for m in re.findall(r"^## (\d+)\.", SPEC_PAGE.read_text(), re.M)}
    name = "SP" + "EC"  # (spelt in two so that this line is no citation itself)
    bare = re.compile(rf"\b{name}(?: sections?\b| §|'s\b|: )")  # citations of the out-of-tree page
    cited = re.compile(r"docs/spec\.md sections? (\d+)(?:[–-](\d+))?")
    for path in _tracked_text_files():
        text = path.read_text(errors="replace")
        for n, line in enumerate(text.splitlines(), 1):
            if bare.search(line) and "sweep SPEC" not in line:
                raise AssertionError(f"{path.relative_to(ROOT)}:{n} cites no docs/spec.md section: {line}")
            for m in cited.finditer(line):
                for s in filter(None, m.groups()):
                    assert int(s) in sections, f"{path.relative_to(ROOT)}:{n}: docs/spec.md has no section {s}"


# pages another lane of this session writes (issue 25's physics twin): named before they land
PENDING: set[str] = set()
PATH = re.compile(r"(?<![\w/.-])((?:allocator|solvers|api|studies|tests|docs|twin)/[\w./-]+)")


def test_every_path_a_page_names_exists():
    missing = []
    for page in PAGES:
        for n, line in enumerate(page.read_text().splitlines(), 1):
            for m in PATH.finditer(line):
                if line[m.end():m.end() + 1] in ("*", "{", "<"):
                    continue  # a pattern (docs/results/sensitivity.*), not a path
                rel = m.group(1).rstrip(".,:;)").rstrip("/")
                if rel not in PENDING and not ((ROOT / rel).exists() or (ROOT / f"{rel}.py").exists()):
                    missing.append(f"{page.relative_to(ROOT)}:{n}: {rel}")
    assert not missing, missing


UNIT = re.compile(r"\((?:[^()]*?[\s(,;])?(?:m|kg|s|rad|N|W|J|ms|N m|kg m\^2|rad/s|m/s|s/m|W/\(N m\)|N m s/rad|"
                  r"dimensionless|m/s\^2|V|Ohm|A|N m/A)[\s),;]|\([^()]* per [^()]*\)|\bN m\b|\bkg\b|\brad\b|\bW\b|"
                  r"\(ms\)|\(s\)|dimensionless|\(m\)")


def test_every_physical_field_in_the_openapi_schema_has_its_unit():
    """Floating-point fields are physical quantities: each says its unit (integers are counts and indices)."""
    from api.app import app

    bad = []
    for model, schema in app.openapi()["components"]["schemas"].items():
        for name, prop in (schema.get("properties") or {}).items():
            if '"number"' in json.dumps(prop) and not UNIT.search(prop.get("description", "")):
                bad.append(f"{model}.{name}: {prop.get('description', '')!r}")
    assert not bad, bad
