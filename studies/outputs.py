"""Where a command's files go, the same for every command that writes files:

- `--out DIR`: the outputs (default: a new folder under the current directory named after the command,
  `./<command>-out`, then `./<command>-out-2`, ... when taken; printed at the start);
- `--update-docs`: also regenerate the committed docs (docs/*.md generated blocks, docs/figures,
  docs/results) of the source checkout the command runs from, whatever the current directory. Without it
  nothing in the repository is written.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

# the source checkout this package runs from (docs/ beside studies/)
CHECKOUT = Path(__file__).resolve().parents[1]
SUFFIX = "-out"


def add_arguments(parser: argparse.ArgumentParser, command: str, docs: str | None = None, note: str = "") -> None:
    """--out DIR and (when the command has committed docs, described by `docs`) --update-docs."""
    parser.add_argument("--out", metavar="DIR", default=None,
                        help=f"directory for the outputs (default: a new folder ./{command}{SUFFIX} under the "
                             f"current directory, ./{command}{SUFFIX}-2 ... when taken){'; ' + note if note else ''}")
    if docs:
        parser.add_argument("--update-docs", action="store_true",
                            help=f"also regenerate the committed docs of the source checkout: {docs} "
                                 "(nothing in the repository is written without it)")


def new_folder(command: str, parent: Path | None = None) -> Path:
    """./<command>-out, or the first of ./<command>-out-2, -3, ... that does not exist."""
    parent = parent or Path.cwd()
    path, n = parent / f"{command}{SUFFIX}", 1
    while path.exists():
        n += 1
        path = parent / f"{command}{SUFFIX}-{n}"
    return path


def out_dir(args: argparse.Namespace, command: str) -> Path:
    """The command's output directory (created), announced on stderr."""
    path = Path(args.out) if getattr(args, "out", None) else new_folder(command)
    path.mkdir(parents=True, exist_ok=True)
    print(f"pcw-allocator {command}: writing to {path}{'' if str(path).endswith('/') else '/'}",
          file=sys.stderr, flush=True)
    return path


def updating_docs(args: argparse.Namespace) -> bool:
    return bool(getattr(args, "update_docs", False))


def docs_path(*parts: str) -> Path:
    """A path under the checkout's docs/ (for --update-docs); a clear error outside a source checkout."""
    root = CHECKOUT / "docs"
    if not root.is_dir():
        raise ValueError(f"--update-docs regenerates the docs of a source checkout; there is none at {CHECKOUT} "
                         "(install with `pip install -e .` from a clone)")
    return root.joinpath(*parts)


def refuse_partial(args: argparse.Namespace, why: str | None) -> None:
    """--update-docs records the full run only: a ValueError naming why this run is partial."""
    if updating_docs(args) and why:
        raise ValueError(f"--update-docs records the full run; this one is partial ({why})")


def publish(src: Path, *dest: str) -> Path:
    """Copy an output file into the checkout's docs (docs/<dest...>); returns the path written."""
    target = docs_path(*dest)
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(src, target)
    print(f"  updated {target.relative_to(CHECKOUT)}", file=sys.stderr)
    return target
