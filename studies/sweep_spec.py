"""Sweep files (TOML or YAML) and their expansion into tasks (issue 16; docs/sweeps.md).

A sweep file has a `[base]` table (the parameters every task starts from), and up to three ways to vary
them: `[grid]` (key -> list of values, the Cartesian product), `[[cases]]` (a list of partial parameter
sets, taken one by one) and `[random]` (`samples` draws from distributions, reproducible with `seed`).
They combine as a product: every case with every grid point with every random sample. `[[parts]]` (each
with its own name, grid, cases and random) are expanded separately and concatenated, each then combined with
the top level's product (one-at-a-time studies). On a key set twice, the later of base < part < top level
wins.

Keys (any of them may be in base, grid, cases or random):

- `robot`: a preset name, a path to a JSON/TOML/YAML description (relative to the sweep file) or an inline
  table; `robot.<path>`: any field of the robot description (docs/spec.md section 6), e.g. `robot.platform.mass`,
  `robot.wheels[0].x`, `robot.wheels[*].offset` (every wheel), `robot.traction.model`; the field is set
  generically, so a field the model does not know fails in that task's row, not in the sweep.
- `speed`: the speed factor k; `scenario`: `paper` (Eq. 41); `trajectory`: a CSV (t, x, y, theta) or NPZ
  (t, pose) file of world poses, splined (replaces the scenario); `duration`: cut to this many seconds;
  `step`: the sampling step (s, default 0.1).
- `criterion`, `backend`, `options.<name>` (Allocator options: delta, tolerance, max_iterations, ...),
  `fallback` (backends tried at a step where `backend` fails), `references` (closed-form schemes computed
  beside: `scheme1`, `scheme2`).
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import os
import re
from dataclasses import dataclass, field

import numpy as np

TOP_KEYS = {"robot", "speed", "scenario", "trajectory", "duration", "step", "criterion", "backend", "fallback",
            "references"}
DEFAULTS = {"robot": "paper-4pcw", "scenario": "paper", "trajectory": None, "speed": 1.0, "duration": None,
            "step": 0.1, "criterion": "energy", "backend": "osqp", "options": {}, "fallback": [], "references": []}
DISTRIBUTIONS = ("uniform", "loguniform", "normal", "choice", "randint")
SPEC_KEYS = {"name", "description", "base", "grid", "cases", "random", "parts", "report", "batch_size"}
_PATH_TOKEN = re.compile(r"([^.\[\]]+)|\[(\*|-?\d+)\]")


class SweepSpecError(ValueError):
    """A sweep file that cannot be expanded; the message names the key."""


@dataclass
class Task:
    """One trajectory stepped by one Allocator: the resolved parameters and the row's parameter columns."""

    task_id: str
    params: dict  # robot (full inline description), trajectory, speed, duration, step, criterion, backend, ...
    columns: dict  # swept key -> value as resolved (scalars; lists and tables as JSON)
    labels: list = field(default_factory=list)  # (part name, {key: value of the part's point}) per occurrence


@dataclass
class Spec:
    name: str
    path: str | None
    base: dict
    top: dict  # {"grid": ..., "cases": ..., "random": ...}
    parts: list  # [{"name": ..., "grid": ..., "cases": ..., "random": ...}]
    report: dict
    batch_size: int | None
    raw: dict

    @property
    def swept_keys(self) -> list:
        """Every key varied anywhere in the file, in the order first met."""
        keys = []
        for block in [self.top, *self.parts]:
            for k in _block_keys(block):
                if k not in keys:
                    keys.append(k)
        return keys


def load_spec(path: str) -> Spec:
    """Read a .toml or .yaml/.yml sweep file."""
    with open(path, "rb") as fh:
        data = fh.read()
    if path.endswith((".yaml", ".yml")):
        import yaml

        raw = yaml.safe_load(data.decode()) or {}
    elif path.endswith(".toml"):
        import tomllib

        raw = tomllib.loads(data.decode())
    else:
        raise SweepSpecError(f"{path}: a sweep file must end in .toml, .yaml or .yml")
    return parse_spec(raw, path)


def parse_spec(raw: dict, path: str | None = None) -> Spec:
    if not isinstance(raw, dict):
        raise SweepSpecError("the sweep file must be a table")
    unknown = set(raw) - SPEC_KEYS
    if unknown:
        raise SweepSpecError(f"{sorted(unknown)[0]}: unknown section; expected one of {sorted(SPEC_KEYS)}")
    base = _flatten_base(raw.get("base") or {})
    for k in base:
        _check_key(k, "base")
    top = _block(raw, "top level")
    parts = []
    for i, p in enumerate(raw.get("parts") or []):
        if not isinstance(p, dict):
            raise SweepSpecError(f"parts[{i}]: must be a table")
        bad = set(p) - {"name", "grid", "cases", "random"}
        if bad:
            raise SweepSpecError(f"parts[{i}].{sorted(bad)[0]}: unknown key; expected name, grid, cases, random")
        parts.append({"name": str(p.get("name", f"part{i}")), **_block(p, f"parts[{i}]")})
    bs = raw.get("batch_size")
    if bs is not None and (not isinstance(bs, int) or bs < 1):
        raise SweepSpecError("batch_size: must be a positive integer")
    return Spec(str(raw.get("name", os.path.splitext(os.path.basename(path or "sweep"))[0])), path, base, top,
                parts, dict(raw.get("report") or {}), bs, raw)


def _flatten_base(base: dict) -> dict:
    """`[base]` may nest `options` as a table: options = {delta = 0} -> options.delta."""
    out = {}
    for k, v in base.items():
        if k == "options" and isinstance(v, dict):
            out.update({f"options.{o}": x for o, x in v.items()})
        else:
            out[k] = v
    return out


def _block(d: dict, where: str) -> dict:
    grid = d.get("grid") or {}
    if not isinstance(grid, dict):
        raise SweepSpecError(f"{where}: grid must be a table of key = [values]")
    for k, v in grid.items():
        _check_key(k, f"{where} grid")
        if not isinstance(v, list) or not v:
            raise SweepSpecError(f"{k}: a grid entry must be a non-empty list of values")
    cases = d.get("cases") or []
    if not isinstance(cases, list) or not all(isinstance(c, dict) for c in cases):
        raise SweepSpecError(f"{where}: cases must be a list of tables")
    cases = [_flatten_base(c) for c in cases]
    for c in cases:
        for k in c:
            _check_key(k, f"{where} cases")
    random = dict(d.get("random") or {})
    if random:
        n = random.get("samples")
        if not isinstance(n, int) or n < 1:
            raise SweepSpecError(f"{where}: random.samples must be a positive integer")
        for k, v in random.items():
            if k in ("samples", "seed"):
                continue
            _check_key(k, f"{where} random")
            if not isinstance(v, dict) or len(v) != 1 or next(iter(v)) not in DISTRIBUTIONS:
                raise SweepSpecError(f"{k}: a random entry must be one of {{{', '.join(DISTRIBUTIONS)} = [...]}}")
    return {"grid": grid, "cases": cases, "random": random}


def _block_keys(block: dict) -> list:
    keys = list(block["grid"])
    for c in block["cases"]:
        keys += [k for k in c if k not in keys]
    keys += [k for k in block["random"] if k not in ("samples", "seed") and k not in keys]
    return keys


def _check_key(key: str, where: str) -> None:
    head = key.split(".", 1)[0].split("[", 1)[0]
    if key.startswith("options."):
        return
    if key.startswith("robot.") and len(key) > 6:
        parse_path(key[6:])
        return
    if head not in TOP_KEYS or key != head:
        raise SweepSpecError(f"{key}: unknown key in {where}; expected one of {sorted(TOP_KEYS)}, "
                             "robot.<field>, options.<name>")


def parse_path(path: str) -> list:
    """'wheels[*].offset' -> ['wheels', '*', 'offset'] (list indices as int)."""
    tokens, pos = [], 0
    for m in _PATH_TOKEN.finditer(path):
        if m.start() != pos and path[pos:m.start()] != ".":
            raise SweepSpecError(f"robot.{path}: cannot parse the field path")
        pos = m.end()
        if m.group(1) is not None:
            tokens.append(m.group(1))
        else:
            tokens.append("*" if m.group(2) == "*" else int(m.group(2)))
    if pos != len(path) or not tokens:
        raise SweepSpecError(f"robot.{path}: cannot parse the field path")
    return tokens


def set_path(obj, tokens: list, value, where: str):
    """Set a (nested) field of a description in place; '*' sets every element of a list."""
    tok, rest = tokens[0], tokens[1:]
    if tok == "*" or isinstance(tok, int):
        if not isinstance(obj, list):
            raise SweepSpecError(f"{where}: [{tok}] applied to something that is not a list")
        idx = range(len(obj)) if tok == "*" else [tok]
        for i in idx:
            if not -len(obj) <= i < len(obj):
                raise SweepSpecError(f"{where}: index {i} out of range (the list has {len(obj)} items)")
            if rest:
                set_path(obj[i], rest, value, where)
            else:
                obj[i] = copy.deepcopy(value)
        return
    if not isinstance(obj, dict):
        raise SweepSpecError(f"{where}: .{tok} applied to something that is not a table")
    if rest:
        if obj.get(tok) is None:
            obj[tok] = [] if rest[0] == "*" or isinstance(rest[0], int) else {}
        set_path(obj[tok], rest, value, where)
    else:
        obj[tok] = copy.deepcopy(value)


def get_path(obj, tokens: list):
    """The value at a path; '*' gives the common value if all elements agree, else the list."""
    if not tokens:
        return obj
    tok, rest = tokens[0], tokens[1:]
    try:
        if tok == "*":
            vals = [get_path(x, rest) for x in obj]
            return vals[0] if vals and all(_same(v, vals[0]) for v in vals) else vals
        return get_path(obj[tok], rest)
    except (KeyError, IndexError, TypeError):
        return None


def _same(a, b):
    return json.dumps(a, sort_keys=True, default=str) == json.dumps(b, sort_keys=True, default=str)


# --- expansion --------------------------------------------------------------------------------------------
def block_points(block: dict) -> list:
    """The points of one block: cases x grid x random samples (each a {key: value} dict)."""
    grid = block["grid"]
    gpts = [dict(zip(grid, vals)) for vals in itertools.product(*grid.values())] if grid else [{}]
    cases = block["cases"] or [{}]
    rpts = [{}]
    r = block["random"]
    if r:
        rng = np.random.default_rng(r.get("seed", 0))
        keys = [k for k in r if k not in ("samples", "seed")]
        rpts = []
        for _ in range(r["samples"]):
            rpts.append({k: _draw(rng, k, r[k]) for k in keys})
    return [{**c, **g, **s} for c in cases for g in gpts for s in rpts]


def _draw(rng, key, dist):
    (kind, args), = dist.items()
    try:
        if kind == "uniform":
            return float(rng.uniform(float(args[0]), float(args[1])))
        if kind == "loguniform":
            return float(math.exp(rng.uniform(math.log(float(args[0])), math.log(float(args[1])))))
        if kind == "normal":
            return float(rng.normal(float(args[0]), float(args[1])))
        if kind == "randint":
            return int(rng.integers(int(args[0]), int(args[1]) + 1))
        if kind == "choice":
            return copy.deepcopy(args[int(rng.integers(len(args)))])
    except (TypeError, ValueError, IndexError) as exc:
        raise SweepSpecError(f"{key}: bad {kind} arguments {args!r}: {exc}") from None
    raise SweepSpecError(f"{key}: unknown distribution {kind}")


def expand(spec: Spec) -> list:
    """The sweep's tasks, unique by task_id, in file order; each carries its (part, point) labels."""
    top_pts = block_points(spec.top)
    parts = [(p["name"], block_points(p)) for p in spec.parts] or [(None, [{}])]
    tasks: dict[str, Task] = {}
    swept = spec.swept_keys
    base_dir = os.path.dirname(os.path.abspath(spec.path)) if spec.path else os.getcwd()
    for pname, ppts in parts:
        for pp in ppts:
            for tp in top_pts:
                flat = {**spec.base, **pp, **tp}
                params = resolve(flat, base_dir)
                tid = task_id(params)
                if tid not in tasks:
                    tasks[tid] = Task(tid, params, columns(params, flat, swept))
                tasks[tid].labels.append((pname, dict(pp)))
    return list(tasks.values())


def resolve(flat: dict, base_dir: str) -> dict:
    """Flat keys -> the task's parameters: the robot description with every robot.<path> applied, etc."""
    p = copy.deepcopy(DEFAULTS)
    robot = flat.get("robot", DEFAULTS["robot"])
    desc = robot_description(robot, base_dir)
    for k, v in flat.items():
        if k.startswith("robot."):
            set_path(desc, parse_path(k[6:]), v, k)
        elif k.startswith("options."):
            p["options"][k[8:]] = v
        elif k != "robot":
            p[k] = v
    p["robot"] = desc
    p["robot_label"] = robot if isinstance(robot, str) else desc.get("name", "inline")
    for k in ("fallback", "references"):
        if isinstance(p[k], str):
            p[k] = [p[k]]
        p[k] = list(p[k] or [])
    if p["speed"] is None or not isinstance(p["speed"], (int, float)) or p["speed"] <= 0:
        raise SweepSpecError(f"speed: must be a number > 0, got {p['speed']!r}")
    p["speed"] = float(p["speed"])
    if p["trajectory"] is not None:
        path = p["trajectory"] if os.path.isabs(p["trajectory"]) else os.path.join(base_dir, p["trajectory"])
        if not os.path.exists(path):
            raise SweepSpecError(f"trajectory: no such file {p['trajectory']!r}")
        with open(path, "rb") as fh:
            digest = hashlib.sha256(fh.read()).hexdigest()[:16]
        p["trajectory"] = {"path": os.path.abspath(path), "sha256": digest}
        p["scenario"] = "file"
    elif p["scenario"] != "paper":
        raise SweepSpecError(f"scenario: unknown scenario {p['scenario']!r}; expected 'paper' or a trajectory file")
    return p


def robot_description(robot, base_dir: str) -> dict:
    from allocator.presets import PRESETS, preset

    if isinstance(robot, dict):
        return copy.deepcopy(robot)
    if not isinstance(robot, str):
        raise SweepSpecError("robot: must be a preset name, a file or an inline table")
    if robot in PRESETS:
        return preset(robot)
    path = robot if os.path.isabs(robot) else os.path.join(base_dir, robot)
    if os.path.exists(path):
        with open(path, "rb") as fh:
            text = fh.read().decode()
        if path.endswith(".json"):
            return json.loads(text)
        if path.endswith(".toml"):
            import tomllib
            return tomllib.loads(text)
        import yaml
        return yaml.safe_load(text)
    raise SweepSpecError(f"robot: {robot!r} is neither a preset ({sorted(PRESETS)}) nor a file")


def task_id(params: dict) -> str:
    """A stable identity of what a task computes (its resolved parameters), for resuming."""
    key = {k: v for k, v in params.items() if k != "robot_label"}
    if isinstance(key.get("trajectory"), dict):
        key["trajectory"] = key["trajectory"]["sha256"]  # the file's content, not where it lies
    return hashlib.sha256(json.dumps(key, sort_keys=True, default=float).encode()).hexdigest()[:20]


def columns(params: dict, flat: dict, swept: list) -> dict:
    """The row's parameter columns: the standard ones and every swept key's resolved value."""
    cols = {"robot": params["robot_label"], "scenario": params["scenario"] if params["trajectory"] is None
            else os.path.basename(params["trajectory"]["path"]),
            "speed": params["speed"], "duration": params["duration"], "criterion": params["criterion"],
            "backend": params["backend"]}
    for k in swept:
        if k.startswith("robot."):
            v = get_path(params["robot"], parse_path(k[6:]))
        elif k.startswith("options."):
            v = params["options"].get(k[8:])
        elif k == "robot":
            v = params["robot_label"]
        elif k == "trajectory":
            v = cols["scenario"]
        else:
            v = params.get(k)
        cols[k] = v if v is None or isinstance(v, (int, float, str, bool)) else json.dumps(v, sort_keys=True)
    return cols
