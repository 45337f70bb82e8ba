"""A URDF's `<transmission>` elements as the wheels' transmissions G (docs/urdf.md, "Transmissions").

Read as ros2_control writes them (a `<transmission>` inside `<ros2_control>`, its class in `<plugin>`, joints
and actuators with a `role` and `<mechanical_reduction>`) and in the classic URDF form (a `<transmission>` at
the robot's top level, its class in `<type>`, `<mechanicalReduction>` on the actuator). The classes of
ros2_control's transmission_interface, with their joint-to-actuator velocity maps (q_dot_a = G_t q_dot_j):

- SimpleTransmission: q_dot_a = n q_dot_j (n: the joint's mechanical_reduction in ros2_control, the
  actuator's in the classic form);
- DifferentialTransmission: q_dot_a1 = a_1 (j_1 q_dot_j1 + j_2 q_dot_j2), q_dot_a2 = a_2 (j_1 q_dot_j1 -
  j_2 q_dot_j2);
- FourBarLinkageTransmission: q_dot_a1 = a_1 j_1 q_dot_j1, q_dot_a2 = a_2 (q_dot_j1 + j_2 q_dot_j2) (joint 1
  the steering joint and joint 2 the wheel joint: the XR4000's coupled caster).

Actuator k of a two-joint transmission drives the motor slot of joint k (rolling or steering), so G's rows
follow the joint order per wheel. Joint offsets (positions only) do not enter the allocation.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from .errors import AllocationInputError

CLASS_PREFIX = "transmission_interface/"


def _reduction(element: ET.Element | None, field: str) -> float:
    """An element's mechanical reduction (1 when absent), != 0 and finite."""
    if element is None:
        return 1.0
    text = None
    for tag in ("mechanical_reduction", "mechanicalReduction"):
        child = element.find(tag)
        if child is not None:
            text = child.text
    if text is None:
        return 1.0
    try:
        value = float(text)
    except ValueError:
        raise AllocationInputError(field, f"mechanical reduction {text.strip()!r} is not a number") from None
    if value == 0 or not math.isfinite(value):
        raise AllocationInputError(field, f"mechanical reduction must be finite and not 0, got {value}")
    return value


def _by_role(elements: list[ET.Element], prefix: str) -> list[ET.Element]:
    """Elements ordered by their role (joint1, joint2 / actuator1, actuator2), else in file order."""
    roles = [e.get("role") for e in elements]
    if all(r is not None for r in roles):
        return sorted(elements, key=lambda e: str(e.get("role")))
    return elements


def _simple(joints, actuators, classic: bool, field: str) -> np.ndarray:
    if len(joints) != 1:
        raise AllocationInputError(field, f"a SimpleTransmission has one joint, got {len(joints)}")
    if classic:
        n = _reduction(actuators[0] if actuators else None, f"{field}.actuator")
    else:
        n = _reduction(joints[0], f"{field}.joint")
    return np.array([[n]])


def _pair(joints, actuators, field: str) -> tuple[float, float, float, float]:
    if len(joints) != 2 or len(actuators) != 2:
        raise AllocationInputError(field, f"has 2 joints and 2 actuators, got {len(joints)} and {len(actuators)}")
    a1, a2 = (_reduction(a, f"{field}.actuator") for a in actuators)
    j1, j2 = (_reduction(j, f"{field}.joint") for j in joints)
    return a1, a2, j1, j2


def _differential(joints, actuators, classic: bool, field: str) -> np.ndarray:
    a1, a2, j1, j2 = _pair(joints, actuators, field)
    return np.array([[a1 * j1, a1 * j2], [a2 * j1, -a2 * j2]])


def _four_bar(joints, actuators, classic: bool, field: str) -> np.ndarray:
    a1, a2, j1, j2 = _pair(joints, actuators, field)
    return np.array([[a1 * j1, 0.0], [a2, a2 * j2]])


CLASSES = {"SimpleTransmission": _simple, "DifferentialTransmission": _differential,
           "FourBarLinkageTransmission": _four_bar}


def _transmission_elements(root: ET.Element) -> list[tuple[ET.Element, bool]]:
    """(element, classic form) for every <transmission> at the top level or inside <ros2_control>."""
    found = [(t, True) for t in root.findall("transmission")]
    for block in root.findall("ros2_control"):
        found += [(t, False) for t in block.findall("transmission")]
    return found


def read_transmissions(path: Path, joint_names: list[str]) -> list[dict | None]:
    """Per wheel the `transmission` of the robot description ({"matrix": G}, joint order [rolling,
    steering]) or None for a wheel without one. joint_names: the robot's joint names in joint order."""
    root = ET.parse(path).getroot()
    n = len(joint_names) // 2
    gears: list[np.ndarray | None] = [None] * n
    covered: dict[str, str] = {}
    index = {name: k for k, name in enumerate(joint_names)}
    for element, classic in _transmission_elements(root):
        name = element.get("name") or "?"
        field = f"transmissions.{name}"
        kind_el = element.find("plugin") if element.find("plugin") is not None else element.find("type")
        kind = (kind_el.text or "").strip() if kind_el is not None else ""
        short = kind[len(CLASS_PREFIX):] if kind.startswith(CLASS_PREFIX) else kind
        if short not in CLASSES:
            raise AllocationInputError(f"{field}.type", f"transmission class {kind!r} is not read; classes: "
                                       f"{[CLASS_PREFIX + c for c in CLASSES]}")
        joints = _by_role(element.findall("joint"), "joint")
        actuators = _by_role(element.findall("actuator"), "actuator")
        names = [j.get("name") or "" for j in joints]
        for jn in names:
            if jn not in index:
                raise AllocationInputError(f"{field}.joint", f"joint {jn!r} is not a wheel or steering joint of "
                                           f"this robot (joints: {joint_names})")
            if jn in covered:
                raise AllocationInputError(f"{field}.joint", f"joint {jn!r} is already in transmission "
                                           f"{covered[jn]!r}")
            covered[jn] = name
        Gt = CLASSES[short](joints, actuators, classic, field)
        wheels = {index[jn] // 2 for jn in names}
        if len(wheels) != 1:
            raise AllocationInputError(field, f"couples joints {names} of different casters; a transmission "
                                       f"couples one caster's wheel and steering joints")
        wheel = wheels.pop()
        previous = gears[wheel]
        G: np.ndarray = np.eye(2) if previous is None else previous
        slots = [index[jn] % 2 for jn in names]  # 0: rolling, 1: steering
        if len(slots) == 2 and slots[0] == slots[1]:
            raise AllocationInputError(field, f"names joint {names[0]!r} twice")
        for k, sk in enumerate(slots):  # actuator k drives joint k's motor slot
            G[sk] = 0.0
            for c, sc in enumerate(slots):
                G[sk, sc] = Gt[k, c]
        gears[wheel] = G
    return [None if G is None else {"matrix": G.tolist()} for G in gears]
