"""`pcw-allocator spec`: the field tables of docs/spec.md, generated from the pydantic models of the HTTP
contract (api/models.py), so the documented robot description, request and response cannot drift from the
code. Each table lists every field with its type, bounds, default and description (the unit is in the
description: tests/studies/test_spec_doc.py checks every numeric field has one).

    pcw-allocator spec                 # print the tables
    pcw-allocator spec --update-docs   # rewrite the generated blocks of docs/spec.md

tests/studies/test_spec_doc.py fails when docs/spec.md's blocks are not what this command makes."""

from __future__ import annotations

import argparse
import json

# (block name, model name in api.models, heading path) of each generated table
BLOCKS = (("robot", "InlineRobot", "robot"), ("request", "AllocateRequest", ""),
          ("response", "AllocateResponse", ""), ("stream", "StreamStep", ""))


def _resolve(schema: dict, defs: dict) -> dict:
    """A property's schema with $ref and single-branch anyOf (x | None) unwrapped."""
    if "$ref" in schema:
        return {**defs[schema["$ref"].split("/")[-1]], **{k: v for k, v in schema.items() if k != "$ref"}}
    branches = [b for b in schema.get("anyOf", []) if b.get("type") != "null"]
    if len(branches) == 1 and "anyOf" in schema:
        return {**_resolve(branches[0], defs), **{k: v for k, v in schema.items() if k != "anyOf"}}
    return schema


def _type(s: dict, defs: dict) -> str:
    s = _resolve(s, defs)
    if "enum" in s:
        return " \\| ".join(f"`{json.dumps(v)}`" for v in s["enum"])
    if "const" in s:
        return f"`{json.dumps(s['const'])}`"
    if "anyOf" in s:
        return " or ".join(_type(b, defs) for b in s["anyOf"] if b.get("type") != "null")
    t = s.get("type")
    if t == "array":
        items = s.get("items", {})
        n = (s.get("minItems"), s.get("maxItems"))
        size = (f"{n[0]}" if n[0] == n[1] and n[0] is not None else
                f"{n[0] or 0}..{n[1] if n[1] is not None else ''}") if any(v is not None for v in n) else ""
        return f"[{_type(items, defs)}]" + (f" ({size})" if size else "")
    if "properties" in s:
        return "object"
    return {"number": "number", "integer": "integer", "string": "string", "boolean": "boolean"}.get(t, t or "any")


def _bounds(s: dict, defs: dict) -> str:
    s = _resolve(s, defs)
    if s.get("type") == "array":
        return _bounds(s.get("items", {}), defs)
    parts = []
    for key, sym in (("exclusiveMinimum", ">"), ("minimum", ">="), ("exclusiveMaximum", "<"), ("maximum", "<=")):
        if key in s:
            parts.append(f"{sym} {s[key]:g}")
    if "maxLength" in s:
        parts.append(f"length <= {s['maxLength']}")
    return ", ".join(parts)


def _rows(schema: dict, defs: dict, prefix: str, rows: list, depth: int = 0) -> None:
    required = set(schema.get("required", []))
    for name, prop in schema.get("properties", {}).items():
        path = f"{prefix}{name}"
        s = _resolve(prop, defs)
        default = prop.get("default", s.get("default"))
        rows.append((path, _type(prop, defs), _bounds(prop, defs),
                     "required" if name in required else ("" if default is None else f"`{json.dumps(default)}`"),
                     (prop.get("description") or s.get("description") or "").replace("|", "\\|").replace("\n", " ")))
        inner = _resolve(s.get("items", {}) if s.get("type") == "array" else s, defs)
        if "properties" in inner and depth < 4:
            _rows(inner, defs, path + ("[i]." if s.get("type") == "array" else "."), rows, depth + 1)


def table(model_name: str) -> str:
    """The markdown table of one model of api.models: every field, nested objects as dotted paths."""
    from api import models

    schema = getattr(models, model_name).model_json_schema()
    defs = schema.get("$defs", {})
    rows: list = []
    _rows(schema, defs, "", rows)
    lines = ["| field | type | bounds | default | description |", "|---|---|---|---|---|"]
    lines += [f"| `{p}` | {t} | {b} | {d} | {desc} |" for p, t, b, d, desc in rows]
    return "\n".join(lines)


def markers(name: str) -> tuple[str, str]:
    return f"<!-- spec:{name}:begin (pcw-allocator spec --update-docs) -->", f"<!-- spec:{name}:end -->"


def blocks() -> dict[str, str]:
    """Every generated block of docs/spec.md by name."""
    return {name: table(model) for name, model, _ in BLOCKS}


def render(text: str) -> str:
    """docs/spec.md's text with every generated block replaced by what the models say now."""
    from .docblocks import splice

    for name, body in blocks().items():
        begin, end = markers(name)
        new = splice(text, begin, end, f"{begin}\n{body}\n{end}")
        if new is None:
            raise ValueError(f"docs/spec.md has no block {begin!r} ... {end!r}")
        text = new
    return text


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--update-docs", action="store_true",
                        help="rewrite the generated field tables of docs/spec.md (from api/models.py)")


def run(args) -> int:
    from studies import outputs

    if args.update_docs:
        path = outputs.docs_path("spec.md")
        new = render(path.read_text())
        changed = new != path.read_text()
        path.write_text(new)
        print(f"{path}: {'updated' if changed else 'already up to date'}")
        return 0
    for name, body in blocks().items():
        print(f"## {name}\n\n{body}\n")
    return 0
