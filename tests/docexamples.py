"""The docs-examples runner (issue 28, item 4): every shell and Python example of README.md and docs/*.md runs,
and what a page shows as an example's output is compared with what it prints now.

Sybil (a well-kept documentation-testing library) reads the pages: the fenced code blocks, the invisible code
blocks and the directives in HTML comments. This module says how each kind of block runs, where, and how a
shown output is compared; tests/test_docs_examples.py makes each runnable block a test (`PAGE:LINE`), and
`python tests/docexamples.py --update PAGE ...` writes the outputs a page shows anew from a run.

Blocks (by the fence's language)
- ```python: run in the page's namespace (one per page, blocks in page order), in the page's work directory.
  When the prose between it and the next block says "prints", that next block (```text) is its printed
  output, compared. `<!-- invisible-code-block: python ... -->` (Sybil's) runs set-up a reader need not see.
- ```console: a line starting `$ ` is a command (continued on the next lines while a quote is open or the
  line ends in a backslash), the lines after it up to the next `$ ` what it prints (standard output and
  error, as a terminal shows them), compared; each command must exit 0.
- ```bash, ```sh: a script (one command a line); it must exit 0 (run with `set -e -o pipefail`); no output is
  shown, none compared.
- Other languages (json, toml, yaml, text, none) are not run.

Directives (an HTML comment right before the block)
- `<!-- skip: next "why" -->` (Sybil's form): the block is not run; the reason is required, and
  tests/test_docs_examples.py keeps the number of such blocks small.
- `<!-- docs-example: slow -->`: run only in the slow part of the suite (pytest's `slow` marker).
- `<!-- docs-example: server -->`: the block starts a server (`pcw-allocator serve`, uvicorn): it runs in the
  background on a free port that stands for the port it names (8000 when it names none), is waited for
  until it listens (uvicorn listens once the application has started; no request is sent, so a page's
  metrics start from zero), and is stopped when the page is done.
- `<!-- docs-example: parse-only "why" -->`: each `pcw-allocator` command of the block is read by the
  command line's own parser (the subcommand and its options exist, the values parse) and not run: for runs
  of minutes, whose quick forms run elsewhere (tests/studies/test_outputs.py).

Where it runs
- Each page runs in a new temporary directory holding a copy of docs/ and `.venv` linked to the running
  environment, so the pages' relative paths work and nothing is written into the repository (a test checks
  `git status`). PATH starts with the environment's bin/; Python's output is unbuffered.
- `127.0.0.1:8000` in commands and code (and any other port that a server block of the page names) is the
  real server's address, and the real port is written back as the page's in outputs. A page without a
  server block of its own shares a `pcw-allocator serve` with default settings, started once.

Comparing a shown output with the actual one (`matches`)
1. Progress bars (tqdm's `NN%|` lines) are dropped from both; whitespace next to JSON punctuation
   (`[]{},:`) is dropped and other runs of whitespace, newlines included, are one space.
2. `...` in the shown output stands for anything (any text, any number of lines).
3. Numbers are compared as numbers: equal when |actual - shown| <= 1e-9 + 1e-6 |shown|
   (5.2974000000000006 is 5.2974, a residual of 3.6e-15 one of 7.1e-15, an iteration count must be equal).
4. Timings match any number: a number followed by a unit of time or rate (`ms`, `s`, `us`, `µs`, `step/s`,
   `it/s`) or after a name that says it is a time (ending in `_ms`, `_s`, `_seconds`, `_seconds_sum`, `time`
   or `duration`: `"solve_time_ms": 1.74`, `..._seconds_sum{...} 0.14`).
Anything else must be equal: text, names, counts, paths (relative to the work directory).
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from sybil import Document, Example, Region
from sybil.parsers.markdown import CodeBlockParser
from sybil.parsers.markdown.lexers import DirectiveInHTMLCommentLexer

ROOT = Path(__file__).resolve().parents[1]
PAGES = ["README.md", *sorted(f"docs/{p.name}" for p in (ROOT / "docs").glob("*.md"))]
RUN_LANGUAGES = ("python", "console", "bash", "sh")
DEFAULT_PORT = 8000
COMMAND_TIMEOUT_S = 300
SERVER_START_TIMEOUT_S = 120
FLAGS = ("slow", "server", "parse-only")

# --- comparing outputs (rules 1-4 of the module docstring) -----------------------------------------------------
NUMBER = r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?"
NUMBER_TOKEN = re.compile(rf"(?<![\w.]){NUMBER}(?![\w.])")
PROGRESS_BAR = re.compile(r"^.*\d+%\|.*$\n?", re.M)
PUNCTUATION_SPACE = re.compile(r"\s*([\[\]{},:])\s*")
TIME_AFTER = re.compile(r"\s?(?:ms|s|us|µs|steps?/s|it/s)\b")
TIME_BEFORE = re.compile(r"(?:_ms|_s|_seconds|_seconds_sum|time|duration)\"?(?:\{[^{}]*\})?[:= ]?$")
REL_TOL, ABS_TOL = 1e-6, 1e-9


def normalise(text: str) -> str:
    """Rule 1: no progress bars, no whitespace around JSON punctuation, every other whitespace run one space."""
    text = PROGRESS_BAR.sub("", text)
    return re.sub(r"\s+", " ", PUNCTUATION_SPACE.sub(r"\1", text)).strip()


def _pattern(shown: str) -> tuple[re.Pattern, list[tuple[float, bool]]]:
    """The shown output as a regular expression, each number a group, `...` any text; and the shown numbers,
    each with whether it is a timing (rule 4)."""
    parts, numbers, pos = [], [], 0
    for m in re.finditer(rf"\.\.\.|{NUMBER_TOKEN.pattern}", shown):
        parts.append(re.escape(shown[pos:m.start()]))
        if m.group() == "...":
            parts.append(".*?")
        else:
            parts.append(f"({NUMBER_TOKEN.pattern})")
            timing = bool(TIME_AFTER.match(shown, m.end()) or TIME_BEFORE.search(shown[:m.start()]))
            numbers.append((float(m.group()), timing))
        pos = m.end()
    parts.append(re.escape(shown[pos:]))
    return re.compile("".join(parts), re.S), numbers


def matches(shown: str, actual: str) -> str | None:
    """None when the actual output is the shown one by rules 1-4, else what differs (for the failure message)."""
    pattern, numbers = _pattern(normalise(shown))
    m = pattern.fullmatch(normalise(actual))
    if m is None:
        return f"the text differs:\n--- shown\n{shown.strip()}\n--- actual\n{actual.strip()}"
    for k, (s, timing) in enumerate(numbers):
        a = float(m.group(k + 1))
        if not timing and abs(a - s) > ABS_TOL + REL_TOL * abs(s):
            return (f"number {k + 1} of the output is {m.group(k + 1)}, the page shows {s!r}:\n--- actual\n"
                    f"{actual.strip()}")
    return None


# --- the blocks of a page -------------------------------------------------------------------------------------
@dataclass
class Block:
    """One region Sybil found: a code block (with the directives before it) or a directive."""

    page: str
    line: int
    language: str
    example: Example
    flags: set[str] = field(default_factory=set)
    skip: str | None = None  # the reason, when a `skip: next` comment precedes it
    parse_only: str | None = None
    output: Block | None = None  # a python block's printed output (the ```text block after "prints")

    @property
    def runnable(self) -> bool:
        return self.language in RUN_LANGUAGES

    @property
    def id(self) -> str:
        return f"{self.page}:{self.line}"

    @property
    def source(self) -> str:
        return str(self.example.parsed)

    def source_span(self) -> tuple[int, int]:
        """Where the block's text is in the page (character offsets)."""
        lexeme = self.example.region.lexemes["source"]
        start = self.example.region.start + lexeme.offset
        return start, start + len(lexeme)


def _directive(name: str) -> DirectiveInHTMLCommentLexer:
    return DirectiveInHTMLCommentLexer(directive=name, arguments=".*?")


def _directive_parser(name: str):
    def parse(document: Document) -> Iterator[Region]:
        for region in _directive(name)(document):
            region.parsed = (name, region.lexemes["arguments"])
            region.evaluator = lambda example: None
            yield region
    return parse


class _Fenced(CodeBlockParser):
    """Every fenced block and invisible code block, whatever its language (the runner decides what runs)."""

    def __init__(self) -> None:
        super().__init__(language="any", evaluator=lambda example: None)

    def __call__(self, document: Document) -> Iterator[Region]:
        for region in self.lexers(document):
            region.parsed = region.lexemes["source"]
            region.evaluator = self._evaluator
            yield region


SKIP_REASON = re.compile(r"""next\s+(["'])(?P<reason>.+)\1\s*$""")
FLAGS_ARGUMENTS = re.compile(r"""(?P<flags>[\w, -]+?)(?:\s+(["'])(?P<reason>.+)\2)?\s*$""")


def parse_page(page: str) -> list[Block]:
    """The page's regions as Blocks, each code block carrying the directives before it."""
    path = ROOT / page
    document = Document.parse(str(path), _Fenced(), _directive_parser("skip"), _directive_parser("docs-example"))
    blocks: list[Block] = []
    pending: dict = {"flags": set(), "skip": None, "parse_only": None}
    for example in document.examples():
        parsed = example.region.parsed
        if isinstance(parsed, tuple):  # a directive
            name, arguments = parsed
            if name == "skip":
                m = SKIP_REASON.match(arguments or "")
                if m is None:
                    raise ValueError(f"{page}:{example.line}: a skip needs its reason: <!-- skip: next \"why\" -->")
                pending["skip"] = m.group("reason")
            else:
                m = FLAGS_ARGUMENTS.match(arguments or "")
                flags = {f.strip() for f in (m.group("flags") if m else "").split(",") if f.strip()}
                if not m or not flags <= set(FLAGS):
                    raise ValueError(f"{page}:{example.line}: unknown docs-example directive {arguments!r}; "
                                     f"known: {FLAGS}")
                if "parse-only" in flags:
                    if not m.group("reason"):
                        raise ValueError(f"{page}:{example.line}: parse-only needs its reason")
                    pending["parse_only"] = m.group("reason")
                pending["flags"] |= flags
            continue
        language = example.region.lexemes["arguments"].strip().split()[0] if example.region.lexemes[
            "arguments"].strip() else ""
        block = Block(page, example.line, language, example, pending["flags"], pending["skip"], pending["parse_only"])
        pending = {"flags": set(), "skip": None, "parse_only": None}
        if language == "text" and blocks and blocks[-1].language == "python":
            between = document.text[blocks[-1].example.end:example.start]
            if "prints" in between:
                blocks[-1].output = block
        blocks.append(block)
    return blocks


# --- servers -------------------------------------------------------------------------------------------------
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Server:
    """A server started from a page's command, in its own process group (stopped by that group's id)."""

    command: str
    port: int
    proc: subprocess.Popen
    log: Path

    def log_text(self) -> str:
        return self.log.read_text(errors="replace") if self.log.exists() else ""

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=20)


def start_server(command: str, port: int, cwd: Path, env: dict) -> Server:
    log = cwd / f"server-{port}.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen(["bash", "-c", command], cwd=cwd, env=env, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True)
    server = Server(command, port, proc, log)
    deadline = time.monotonic() + SERVER_START_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"the server `{command}` exited ({proc.returncode}):\n{server.log_text()[-3000:]}")
        try:  # uvicorn listens once the application's start-up is done (the solve processes ready)
            socket.create_connection(("127.0.0.1", port), timeout=2).close()
            return server
        except OSError:
            time.sleep(0.2)
    server.stop()
    raise AssertionError(f"the server `{command}` did not listen within {SERVER_START_TIMEOUT_S} s:\n"
                         f"{server.log_text()[-3000:]}")


_shared: dict[str, Server] = {}


def shared_server() -> Server:
    """`pcw-allocator serve` with default settings on a free port: 127.0.0.1:8000 of pages without their own."""
    if "server" not in _shared:
        cwd = Path(tempfile.mkdtemp(prefix="docs-shared-server-"))
        port = free_port()
        _shared["server"] = start_server(f"pcw-allocator serve --port {port} --log-level warning", port, cwd,
                                         run_env())
    return _shared["server"]


def stop_shared_server() -> None:
    server = _shared.pop("server", None)
    if server is not None:
        server.stop()
        shutil.rmtree(server.log.parent, ignore_errors=True)


def run_env() -> dict:
    bin_dir = str(Path(sys.executable).parent)
    return {**os.environ, "PATH": os.pathsep.join([bin_dir, os.environ.get("PATH", "")]), "PYTHONUNBUFFERED": "1",
            "COLUMNS": "120", "NO_COLOR": "1"}


# --- running a page --------------------------------------------------------------------------------------------
def console_commands(source: str) -> list[tuple[str, int, int]]:
    """A console block's commands, each with where its shown output is in the block (start, end offsets)."""
    commands: list[list] = []
    lines = source.splitlines(keepends=True)
    pos, k = 0, 0
    while k < len(lines):
        line = lines[k]
        if line.startswith("$ "):
            command = line[2:].rstrip("\n")
            while _open(command) and k + 1 < len(lines):
                pos += len(lines[k])
                k += 1
                command += "\n" + lines[k].rstrip("\n")
            commands.append([command, pos + len(lines[k]), pos + len(lines[k])])
        elif commands:
            commands[-1][2] = pos + len(line)
        elif line.strip():
            raise ValueError(f"a console block starts with its command (`$ ...`), not {line!r}; a synopsis is "
                             "```text")
        pos += len(lines[k])
        k += 1
    return [(c, a, b) for c, a, b in commands]


def _open(command: str) -> bool:
    """Whether a shell command goes on on the next line (an open quote, or a trailing backslash)."""
    if command.endswith("\\"):
        return True
    try:
        shlex.split(command, comments=True)
    except ValueError:
        return True
    return False


class PageRun:
    """One page's run: its work directory, namespace, servers and the port of each port it names."""

    def __init__(self, page: str) -> None:
        self.page = page
        self.blocks = parse_page(page)
        self.workdir = Path(tempfile.mkdtemp(prefix="docs-" + page.replace("/", "-").replace(".md", "") + "-"))
        shutil.copytree(ROOT / "docs", self.workdir / "docs")
        (self.workdir / ".venv").symlink_to(Path(sys.executable).parent.parent)
        self.env = run_env()
        self.ports: dict[int, int] = {}
        self.servers: list[Server] = []
        self.namespace: dict = {"__name__": "__docs__"}
        self.done: set[int] = set()
        self.updates: dict[int, tuple[int, int, str]] = {}  # block index -> (start, end, new text)

    # ports
    def _real_port(self, port: int) -> int:
        if port not in self.ports:
            if port != DEFAULT_PORT:
                raise AssertionError(f"{self.page}: 127.0.0.1:{port} is named before a server block starts it")
            self.ports[port] = shared_server().port
        return self.ports[port]

    def to_real(self, text: str) -> str:
        def sub(m: re.Match) -> str:
            return f"{m.group(1)}:{self._real_port(int(m.group(2)))}"
        return re.sub(r"\b(127\.0\.0\.1|localhost):(\d{4,5})\b", sub, text)

    def to_page(self, text: str) -> str:
        for page_port, real in self.ports.items():
            text = re.sub(rf"\b(127\.0\.0\.1|localhost):{real}\b", rf"\1:{page_port}", text)
        return text.replace(str(self.workdir) + "/", "").replace(str(self.workdir), ".")

    # running
    def run(self, index: int, include_slow: bool = True) -> None:
        """Run block `index`, after the earlier runnable blocks of the page not yet run (in page order)."""
        for k in range(index):
            b = self.blocks[k]
            if k not in self.done and b.runnable and b.skip is None and ("slow" not in b.flags or include_slow):
                self._run(k)
        self._run(index)

    def _run(self, index: int) -> None:
        self.done.add(index)
        block = self.blocks[index]
        runner = {"python": self._python, "console": self._console, "bash": self._script, "sh": self._script}
        if block.parse_only is not None:
            self._parse_only(block)
        elif "server" in block.flags:
            self._server(block)
        else:
            runner[block.language](index, block)

    def _python(self, index: int, block: Block) -> None:
        source = self.to_real(block.source)
        example = block.example
        code = compile("\n" * (example.line + example.parsed.line_offset) + source, str(ROOT / self.page), "exec")
        out = io.StringIO()
        cwd, path = os.getcwd(), os.environ.get("PATH", "")
        try:
            os.chdir(self.workdir)
            os.environ["PATH"] = self.env["PATH"]
            with contextlib.redirect_stdout(out):
                exec(code, self.namespace)
        finally:
            os.chdir(cwd)
            os.environ["PATH"] = path
            self.namespace.pop("__builtins__", None)
        if block.output is not None:
            actual = self.to_page(out.getvalue())
            self._compare(index, block.output, block.output.source, actual, block.output.source_span())

    def _shell(self, command: str, timeout: float = COMMAND_TIMEOUT_S) -> subprocess.CompletedProcess:
        return subprocess.run(["bash", "-o", "pipefail", "-c", self.to_real(command)], cwd=self.workdir, env=self.env,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=timeout,
                              stdin=subprocess.DEVNULL)

    def _console(self, index: int, block: Block) -> None:
        start, _ = block.source_span()
        for command, a, b in console_commands(block.source):
            p = self._shell(command)
            actual = self.to_page(p.stdout)
            if p.returncode != 0:
                raise AssertionError(f"{block.id}: `{command}` exited {p.returncode}:\n{actual[-3000:]}")
            self._compare(index, block, block.source[a:b], actual, (start + a, start + b))

    def _script(self, index: int, block: Block) -> None:
        p = self._shell("set -e\n" + block.source)
        if p.returncode != 0:
            raise AssertionError(f"{block.id}: the script exited {p.returncode}:\n{self.to_page(p.stdout)[-3000:]}")

    def _server(self, block: Block) -> None:
        """Each command of the block is a server: started on a free port for the one it names, until it listens."""
        for line in block.source.splitlines():
            command = " ".join(shlex.split(line, comments=True))
            if not command:
                continue
            m = re.search(r"--port[ =](\d+)", command)
            page_port = int(m.group(1)) if m else DEFAULT_PORT
            real = free_port()
            command = re.sub(r"--port[ =]\d+", f"--port {real}", command) if m else f"{command} --port {real}"
            self.ports[page_port] = real
            self.servers.append(start_server(command, real, self.workdir, self.env))

    def _parse_only(self, block: Block) -> None:
        from studies.cli import build_parser

        parser = build_parser()
        checked = 0
        for line in block.source.splitlines():
            words = shlex.split(line, comments=True)
            while words and re.fullmatch(r"\w+=.*", words[0]):
                words = words[1:]
            if not words or Path(words[0]).name != "pcw-allocator":
                continue
            try:
                parser.parse_args(words[1:])
            except SystemExit as exc:
                raise AssertionError(f"{block.id}: `{line}` is not a command line of this pcw-allocator") from exc
            checked += 1
        assert checked, f"{block.id}: parse-only, but no pcw-allocator command in the block"

    def _compare(self, index: int, block: Block, shown: str, actual: str, span: tuple[int, int]) -> None:
        why = matches(shown, actual)
        if why is None:
            return
        if "..." not in shown:
            self.updates[len(self.updates)] = (span[0], span[1], actual if actual.endswith("\n") else actual + "\n")
        raise AssertionError(f"{block.id}: the output shown is not what it prints now ({why})\n"
                             f"(rewrite it with `python tests/docexamples.py --update {self.page}`)")

    def close(self) -> None:
        for server in self.servers:
            server.stop()
        self.servers.clear()
        shutil.rmtree(self.workdir, ignore_errors=True)

    def write_updates(self) -> int:
        """Write the outputs that differ into the page (last first, so the offsets hold)."""
        text = (ROOT / self.page).read_text()
        for start, end, new in sorted(self.updates.values(), reverse=True):
            text = text[:start] + new + text[end:]
        (ROOT / self.page).write_text(text)
        return len(self.updates)


def main(argv: list[str]) -> int:
    """`python tests/docexamples.py [--update] [PAGE ...]`: run the pages' blocks (slow ones included); with
    --update, write each output that differs into its page (outputs with `...` are left to be edited)."""
    update = "--update" in argv
    pages = [a for a in argv if not a.startswith("--")] or PAGES
    failures = 0
    try:
        for page in pages:
            run = PageRun(page)
            try:
                for k, b in enumerate(run.blocks):
                    if not b.runnable or b.skip is not None or k in run.done:
                        continue
                    try:
                        run.run(k)
                        print(f"ok    {b.id}")
                    except Exception as exc:  # report and go on: the update wants every block's output
                        failures += 1
                        print(f"FAIL  {b.id}: {str(exc)[:2000]}")
                if update and run.updates:
                    print(f"{page}: {run.write_updates()} outputs written")
            finally:
                run.close()
    finally:
        stop_shared_server()
    return 1 if failures else 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main(sys.argv[1:]))
