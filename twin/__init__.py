"""The physics twin (issue 25, docs/twin.md): a Robot as a MuJoCo model, run in closed loop with an Allocator.

Needs the `[twin]` extra (MuJoCo from PyPI): `pip install -e '.[twin]'`.
"""

from __future__ import annotations

try:
    import mujoco  # noqa: F401
except ModuleNotFoundError as exc:  # pragma: no cover - depends on the installation
    raise ModuleNotFoundError("the physics twin needs MuJoCo: pip install -e '.[twin]' (docs/twin.md)",
                              name="mujoco") from exc
