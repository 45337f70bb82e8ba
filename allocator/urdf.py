"""Robots from URDF files (docs/urdf.md): `load_urdf(path)` and `urdf_description(path)`.

A PCW robot's URDF is a platform (the root link and every link fixed to it) carrying n casters; each caster
is a `continuous` steering joint about the platform's +z axis whose subtree holds exactly one `continuous`
wheel joint about a horizontal axis. At zero joint angles (docs/spec.md section 1) each wheel trails its steering
axis along -x, so that phi = 0 rolls along +x, and the wheel axis is +y (positive rho rolls forward). From
the file come:

- the steering axis position (x, y): the steering joint's origin in the platform frame;
- the caster offset b: the horizontal distance from the steering axis to the wheel joint's origin;
- the wheel radius r: the wheel link's collision cylinder (or, without one, its visual cylinder), whose axis
  must lie along the wheel axis;
- the PCW mass: every link of the caster's subtree (the model lumps it at the wheel centre);
- the rolling inertia I_r: the wheel joint's subtree about the wheel axis; the steering inertia I_s: the
  caster's subtree about the steering axis (each link's own inertia plus m d^2);
- the platform: mass, mass centre (x, y) and yaw inertia about that mass centre of the root link and the
  links fixed to it;
- the joint names, in joint order (rolling_1, steering_1, ...) as `joint_names`;
- each PCW's `bodies` (docs/spec.md section 9): the caster link (the links that steer but do not roll: mass, mass
  centre, yaw inertia), the wheel (mass, axle and yaw inertias), no rotors; so a URDF robot has rigid-body
  dynamics unless the side file (or `options`) says `dynamics = "paper"`;
- each caster's transmission G from the `<transmission>` elements (allocator.urdf_transmissions).

What a URDF does not hold, the motor limits (`motor`) and the energy coefficients (`energy`), and what it
may not (`traction`, `friction`, `limits`, `name`, `description`) come from a side file next to the URDF,
`<file>.urdf.toml` or `<file>.urdf.json`, or from `options=` (which wins over the side file key by key).
Every problem is an `AllocationInputError` naming the joint, link or side-file entry at fault.

`yourdfpy` is imported only here, when a URDF is read.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import AllocationInputError

if TYPE_CHECKING:
    from .robot import Robot

AXIS_TOL = 1e-6  # |sin| of the angle by which an axis may miss vertical, horizontal or parallel
SIDE_SUFFIXES = (".toml", ".json")
SIDE_KEYS = ("name", "description", "motor", "traction", "energy", "friction", "limits", "dynamics")
WHEEL_COM_TOL = 1e-4  # m: how far (horizontally) a wheel's mass centre may sit from the wheel centre
REQUIRED_SIDE = {"motor": "the motor torque limits (rolling_torque, steering_torque, N m)",
                 "energy": "the energy coefficients (rolling_kappa_a, rolling_kappa_b, steering_kappa_a, "
                           "steering_kappa_b; Table 1)"}
_Z = np.array([0.0, 0.0, 1.0])


def load_urdf(path: str | os.PathLike, options: Mapping | None = None) -> Robot:
    """The Robot of a URDF file plus its side file (or `options`)."""
    from .robot import build_robot

    return build_robot(urdf_description(path, options))


def side_file(path: str | os.PathLike) -> Path | None:
    """The side file of a URDF (`robot.urdf.toml` or `robot.urdf.json`), if there is one."""
    p = Path(path)
    for suffix in SIDE_SUFFIXES:
        candidate = p.with_name(p.name + suffix)
        if candidate.is_file():
            return candidate
    return None


def read_side(path: str | os.PathLike) -> dict:
    """A side file's contents (TOML or JSON object) with its keys checked."""
    p = Path(path)
    try:
        if p.suffix == ".toml":
            import tomllib

            data = tomllib.loads(p.read_text())
        else:
            data = json.loads(p.read_text())
    except (OSError, ValueError) as e:  # tomllib.TOMLDecodeError and JSONDecodeError are ValueErrors
        raise AllocationInputError("side_file", f"cannot read {p}: {e}") from None
    if not isinstance(data, dict):
        raise AllocationInputError("side_file", f"{p} must hold an object (a table)")
    return data


def urdf_description(path: str | os.PathLike, options: Mapping | None = None) -> dict:
    """The inline robot description (docs/spec.md section 6, plus `joint_names`) of a URDF and its side file."""
    path = Path(path)
    if not path.is_file():
        raise AllocationInputError("robot", f"URDF file {str(path)!r} not found")
    side_path = side_file(path)
    extra = read_side(side_path) if side_path is not None else {}
    if options is not None:
        if not isinstance(options, Mapping):
            raise AllocationInputError("options", "must be an object with the side file's entries")
        extra = {**extra, **dict(options)}
    unknown = sorted(set(extra) - set(SIDE_KEYS))
    if unknown:
        where = side_path or "options"
        raise AllocationInputError(f"side_file.{unknown[0]}", f"unknown entry in {where}; expected one of "
                                   f"{list(SIDE_KEYS)} (the rest comes from the URDF)")
    for key, what in REQUIRED_SIDE.items():
        if key not in extra:
            names = " or ".join(str(path.with_name(path.name + s)) for s in SIDE_SUFFIXES)
            found = f" ({side_path} has none)" if side_path is not None else ""
            raise AllocationInputError(key, f"{what} are not in a URDF: give a `{key}` table in {names}"
                                       f"{found}, or options={{'{key}': {{...}}}}")

    model = _parse(path)
    desc = _geometry(model, path)
    from .urdf_transmissions import read_transmissions  # the <transmission> elements (issue 30)

    for wheel, transmission in zip(desc["wheels"], read_transmissions(path, desc["joint_names"])):
        if transmission is not None:
            wheel["transmission"] = transmission
    desc["name"] = str(extra.get("name", desc["name"]))
    for key in ("description", "motor", "traction", "energy", "friction", "limits", "dynamics"):
        if key in extra:
            desc[key] = extra[key]
    return desc


# --- reading ---------------------------------------------------------------------------------------------
def _parse(path: Path):
    try:
        import yourdfpy
    except ModuleNotFoundError:  # pragma: no cover - a core dependency; the message helps a trimmed install
        raise AllocationInputError("robot", "reading a URDF needs the yourdfpy package "
                                   "(pip install yourdfpy)") from None
    import xml.etree.ElementTree as ET

    try:  # yourdfpy quietly recovers from broken XML; a URDF that is not well-formed is refused here
        ET.parse(path)
    except ET.ParseError as e:
        raise AllocationInputError("robot", f"cannot parse URDF {str(path)!r}: {e}") from None
    try:
        return yourdfpy.URDF.load(str(path), build_scene_graph=False, build_collision_scene_graph=False,
                                  load_meshes=False, load_collision_meshes=False)
    except Exception as e:  # lxml's and yourdfpy's parse errors have no common base
        raise AllocationInputError("robot", f"cannot parse URDF {str(path)!r}: {e}") from None


def _unit(v, field: str) -> np.ndarray:
    a = np.asarray(v if v is not None else (1.0, 0.0, 0.0), dtype=float)  # URDF's default axis is x
    norm = float(np.linalg.norm(a))
    if not math.isfinite(norm) or norm == 0:
        raise AllocationInputError(field, f"axis {a.tolist()} has no direction")
    return a / norm


def _origin(T) -> np.ndarray:
    return np.eye(4) if T is None else np.asarray(T, dtype=float)


class _Tree:
    """Links and joints of the URDF, children by link, transforms at zero joint angles."""

    def __init__(self, model, path: Path) -> None:
        robot = model.robot
        self.links = {link.name: link for link in robot.links}
        self.joints = list(robot.joints)
        self.children: dict[str, list] = {name: [] for name in self.links}
        children = set()
        for j in self.joints:
            if j.parent not in self.links or j.child not in self.links:
                raise AllocationInputError(f"joints.{j.name}", f"connects unknown links {j.parent!r} -> {j.child!r}")
            self.children[j.parent].append(j)
            children.add(j.child)
        roots = [name for name in self.links if name not in children]
        if len(roots) != 1:
            raise AllocationInputError("robot", f"URDF {str(path)!r} must be one tree with one root link (the "
                                       f"platform); roots: {roots}")
        self.root = roots[0]

    def subtree(self, joint) -> list[tuple[str, np.ndarray]]:
        """(link, transform of the link relative to the joint's frame) for every link below the joint."""
        out, stack = [], [(joint.child, np.eye(4))]
        while stack:
            name, T = stack.pop()
            out.append((name, T))
            for j in self.children[name]:
                stack.append((j.child, T @ _origin(j.origin)))
        return out

    def joints_below(self, joint) -> list[tuple[Any, np.ndarray]]:
        """(joint, transform of its frame relative to `joint`'s frame) for the joints below it."""
        out = []
        for name, T in self.subtree(joint):
            for j in self.children[name]:
                out.append((j, T @ _origin(j.origin)))
        return out


def _inertial(link) -> tuple[float, np.ndarray, np.ndarray]:
    """mass, centre of mass and inertia tensor (about the centre of mass) in the link frame."""
    inertial = getattr(link, "inertial", None)
    if inertial is None or inertial.mass is None:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    T = _origin(inertial.origin)
    R = T[:3, :3]
    inertia = np.zeros((3, 3)) if inertial.inertia is None else np.asarray(inertial.inertia, dtype=float)
    mass = float(inertial.mass)
    if mass < 0 or not math.isfinite(mass):
        raise AllocationInputError(f"links.{link.name}.inertial.mass", f"must be finite and >= 0, got {mass}")
    return mass, T[:3, 3].copy(), R @ inertia @ R.T


def _about_axis(parts, point: np.ndarray, axis: np.ndarray) -> float:
    """Moment of inertia of the (mass, com, inertia) parts about the line through `point` along `axis`."""
    total = 0.0
    for mass, com, inertia in parts:
        d = com - point
        d_perp = d - (d @ axis) * axis
        total += float(axis @ inertia @ axis) + mass * float(d_perp @ d_perp)
    return total


def _parts(tree: _Tree, links) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """(mass, com, inertia) of each (link, transform) in the frame the transforms map into."""
    out = []
    for name, T in links:
        mass, com, inertia = _inertial(tree.links[name])
        R = T[:3, :3]
        out.append((mass, T[:3, :3] @ com + T[:3, 3], R @ inertia @ R.T))
    return out


def _cylinder(tree: _Tree, link_name: str):
    link = tree.links[link_name]
    for kind in ("collisions", "visuals"):
        for item in getattr(link, kind, None) or ():
            geometry = getattr(item, "geometry", None)
            cylinder = getattr(geometry, "cylinder", None) if geometry is not None else None
            if cylinder is not None:
                return kind[:-1], cylinder, _origin(item.origin)
    return None


def _bodies(link: list, wheel: list, Rs: np.ndarray, centre: np.ndarray, wheel_axis: np.ndarray,
            steering_axis: np.ndarray, wheel_field: str) -> dict:
    """A PCW's `bodies` (allocator.bodies) from its links' inertials, all in the steering joint's frame: the
    caster link (the links that steer but do not roll) with its mass centre as (along, across) at zero
    steering and its yaw inertia about it; the wheel (the wheel joint's subtree), whose mass centre must be
    on the wheel centre (within WHEEL_COM_TOL horizontally), with its axle and yaw inertias. No rotors: a URDF
    has no rotor inertia."""
    mc = sum(m for m, _, _ in link)
    com = np.sum([m * c for m, c, _ in link], axis=0) / mc if mc > 0 else np.zeros(3)
    along, across = (Rs @ com)[:2]  # at zero steering the caster frame's axes are the platform's x and y
    mw = sum(m for m, _, _ in wheel)
    if mw > 0:
        off = np.sum([m * c for m, c, _ in wheel], axis=0) / mw - centre
        horizontal = Rs @ (off - (off @ steering_axis) * steering_axis)
        if float(np.hypot(horizontal[0], horizontal[1])) > WHEEL_COM_TOL:
            raise AllocationInputError(f"{wheel_field}.inertial", f"the wheel's mass centre is "
                                       f"{np.round(horizontal[:2], 6).tolist()} m (horizontally) from the wheel "
                                       f"centre; the rigid model needs it there (within {WHEEL_COM_TOL:g} m)")
    return {"caster": {"mass": float(mc), "com": [float(along), float(across)],
                       "yaw_inertia": _about_axis(link, com, steering_axis)},
            "wheel": {"mass": float(mw), "axle_inertia": _about_axis(wheel, centre, wheel_axis),
                      "yaw_inertia": _about_axis(wheel, centre, steering_axis)},
            "rotor": {"rolling": 0.0, "steering": 0.0}}


def _angle_deg(v: np.ndarray) -> float:
    return math.degrees(math.atan2(v[1], v[0]))


def _geometry(model, path: Path) -> dict:
    tree = _Tree(model, path)
    # the platform: the root and every link reached from it through fixed joints; its continuous joints
    # are the steering joints
    platform: list[tuple[str, np.ndarray]] = []
    steering: list[tuple[Any, np.ndarray]] = []
    stack = [(tree.root, np.eye(4))]
    while stack:
        name, T = stack.pop()
        platform.append((name, T))
        for j in tree.children[name]:
            Tj = T @ _origin(j.origin)
            if j.type == "fixed":
                stack.append((j.child, Tj))
            elif j.type == "continuous":
                steering.append((j, Tj))
            else:
                raise AllocationInputError(f"joints.{j.name}.type", f"is {j.type!r}: a PCW robot's platform "
                                           f"carries only fixed joints and continuous steering joints")
    if len(steering) < 2:
        raise AllocationInputError("robot", f"URDF {str(path)!r} has {len(steering)} continuous steering "
                                   f"joint(s) on the platform {tree.root!r}; a PCW robot needs at least 2")
    steering.sort(key=lambda jt: [j.name for j in tree.joints].index(jt[0].name))  # file order

    wheels, names = [], []
    for js, Ts in steering:
        f = f"joints.{js.name}"
        Rs = Ts[:3, :3]
        axis_s = Rs @ _unit(js.axis, f"{f}.axis")
        if np.linalg.norm(np.cross(axis_s, _Z)) > AXIS_TOL:
            raise AllocationInputError(f"{f}.axis", f"steering axis not vertical: it is {np.round(axis_s, 6).tolist()} "
                                       f"in the platform frame of {tree.root!r}, must be +z (0, 0, 1)")
        if axis_s[2] < 0:
            raise AllocationInputError(f"{f}.axis", "steering axis points down (-z): positive steering angles "
                                       "must turn counter-clockwise about the platform's +z (docs/spec.md section 1)")
        below = tree.joints_below(js)
        moving = [(j, T) for j, T in below if j.type != "fixed"]
        if len(moving) != 1 or moving[0][0].type != "continuous":
            kinds = [f"{j.name} ({j.type})" for j, _ in moving]
            raise AllocationInputError(f, f"caster below steering joint {js.name!r} must hold exactly one "
                                       f"continuous wheel joint (and fixed joints); it holds {kinds or 'none'}")
        jw, Tw = moving[0]  # the wheel joint's frame relative to the steering joint's frame
        fw = f"joints.{jw.name}"
        axis_w = Rs @ Tw[:3, :3] @ _unit(jw.axis, f"{fw}.axis")  # in the platform frame
        if abs(axis_w[2]) > AXIS_TOL:
            raise AllocationInputError(f"{fw}.axis", f"wheel axis not horizontal: it is "
                                       f"{np.round(axis_w, 6).tolist()} in the platform frame (z component "
                                       f"{axis_w[2]:.3g}), must lie in the ground plane")
        d = Rs @ Tw[:3, 3]  # wheel centre relative to the steering axis, platform frame
        b = math.hypot(d[0], d[1])
        if b <= 0:
            raise AllocationInputError(f"{fw}.origin", "the wheel sits on the steering axis (caster offset b = 0): "
                                       "a PCW's wheel trails its steering axis")
        e = np.array([-d[0], -d[1], 0.0]) / b  # rolling direction: from the wheel centre to the axis
        if abs(axis_w @ e) > AXIS_TOL:
            raise AllocationInputError(f"{fw}.axis", f"wheel axis {np.round(axis_w, 6).tolist()} is not "
                                       f"perpendicular to the caster offset (the wheel must roll toward its "
                                       f"steering axis)")
        if np.linalg.norm(e - np.array([1.0, 0.0, 0.0])) > AXIS_TOL:
            raise AllocationInputError(f"{f}.origin", f"at zero steering angle the wheel must trail the steering "
                                       f"axis along -x (docs/spec.md section 1: phi = 0 rolls along +x); it rolls at "
                                       f"{_angle_deg(e):.6g} deg: turn the steering joint's origin by "
                                       f"{-_angle_deg(e):.6g} deg of yaw")
        if np.linalg.norm(np.cross(axis_w, _Z) - e) > AXIS_TOL:
            raise AllocationInputError(f"{fw}.axis", f"wheel axis is {np.round(axis_w, 6).tolist()}: it must be "
                                       f"+y at zero steering angle, so that a positive wheel angle rolls along "
                                       f"+x (docs/spec.md section 1)")
        found = _cylinder(tree, jw.child)
        if found is None:
            raise AllocationInputError(f"links.{jw.child}", "no cylinder geometry (collision or visual) to take "
                                       "the wheel radius from")
        kind, cylinder, Tg = found
        axis_c = Rs @ Tw[:3, :3] @ Tg[:3, :3] @ _Z  # the cylinder's axis is its local z
        if np.linalg.norm(np.cross(axis_c, axis_w)) > AXIS_TOL:
            raise AllocationInputError(f"links.{jw.child}.{kind}", f"the wheel cylinder's axis "
                                       f"{np.round(axis_c, 6).tolist()} is not along the wheel axis "
                                       f"{np.round(axis_w, 6).tolist()}")
        radius = float(cylinder.radius)

        caster_links = tree.subtree(js)  # relative to the steering frame
        caster = _parts(tree, caster_links)
        wheel_links = [(name, Tw @ T) for name, T in tree.subtree(jw)]
        wheel = _parts(tree, wheel_links)
        axis_s_local = _unit(js.axis, f"{f}.axis")
        wheel_axis_local = Tw[:3, :3] @ _unit(jw.axis, f"{fw}.axis")
        wheel_names = {name for name, _ in wheel_links}
        link = _parts(tree, [(name, T) for name, T in caster_links if name not in wheel_names])
        wheels.append({
            "x": float(Ts[0, 3]), "y": float(Ts[1, 3]), "radius": radius, "offset": float(b),
            "mass": float(sum(m for m, _, _ in caster)),
            "rolling_inertia": _about_axis(wheel, Tw[:3, 3], wheel_axis_local),
            "steering_inertia": _about_axis(caster, np.zeros(3), axis_s_local),
            "bodies": _bodies(link, wheel, Rs, Tw[:3, 3], wheel_axis_local, axis_s_local, f"links.{jw.child}"),
        })
        names += [jw.name, js.name]

    parts = _parts(tree, platform)
    mass = sum(m for m, _, _ in parts)
    if mass <= 0:
        raise AllocationInputError(f"links.{tree.root}.inertial", "the platform (root link and the links fixed "
                                   "to it) has no mass")
    com: np.ndarray = np.sum([m * c for m, c, _ in parts], axis=0) / mass
    desc = {
        "name": str(model.robot.name or path.stem),
        "wheels": wheels,
        "platform": {"mass": float(mass), "inertia": _about_axis(parts, com, _Z),
                     "com": [float(com[0]), float(com[1])]},
        "joint_names": names,
    }
    return desc
