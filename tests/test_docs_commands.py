"""Every command shown in the documentation runs.

The fenced ``sh`` blocks of README.md and docs/*.md (and docker/README.md, whose blocks all
need a Docker host) are run, page by page and in order, in a
scratch directory laid out like a clone of the repository (``docs/``, ``docker/``,
``drivers/``, ``models/`` and ``README.md`` linked in) plus a small corpus in ``corpus/``
(``streamprim corpus --out corpus --subjects 2 --stimuli 3``), with ``streamprim`` on PATH
and a real Mosquitto broker on a free port: ``mqtt://localhost:1883`` in a command means
that broker. No ``STREAMPRIM_*`` variable is set, as in a reader's shell (a ``replay``
without ``--broker`` prints, as the page says). The markers after the language word
(docs/development.md):

* ``sh``: run, as one bash script (``bash -e``, as pasted into a shell: a pipe's status is
  its last command's); it must exit 0 within two minutes;
* ``sh background``: a command that runs until stopped. It is started, the test waits for
  its first line of output (it is ready), runs the page's next ``sh`` block, then sends
  SIGINT (Ctrl-C) and expects a clean exit (0 or 130, no traceback);
* ``sh hardware`` (a FASTRAK), ``sh host`` (root, Docker, systemd, udev): shown, not run;
* ``text`` / ``console``: output, never run.

Blocks that are not run are not unchecked: every ``streamprim ...`` command in every ``sh``
block, whatever its marker, must parse with the real command-line parser, so a renamed flag
in the docs fails here. The README's Quick start block (which creates a virtual
environment and installs from the package index) is checked that way and by
tests/test_demo.py, which runs its first command's ``streamprim demo``; CI runs its second.
Likewise a block of nothing but ``streamprim demo`` commands is left to tests/test_demo.py.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from conftest import Mosquitto, require_mosquitto

from streamprim.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), ROOT / "docker" / "README.md"]
LINKED = ("docs", "docker", "drivers", "models", "README.md", "LICENSE")
NOT_RUN = {"hardware", "host"}
SHELLS = {"sh", "bash", "shell"}
BLOCK_TIMEOUT_S = 120
READY_TIMEOUT_S = 30
LOCAL_BROKER = re.compile(r"mqtt://(?:localhost|127\.0\.0\.1):1883\b")
_FENCE = re.compile(r"^(?P<indent>[ \t]*)(?P<fence>`{3,}|~{3,})(?P<info>[^`]*)$")


@dataclass(frozen=True)
class Block:
    page: Path
    line: int  # 1-based line of the opening fence
    lang: str
    markers: tuple[str, ...]
    text: str

    @property
    def where(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line}"

    @property
    def is_shell(self) -> bool:
        return self.lang in SHELLS

    @property
    def runs(self) -> bool:
        if not self.is_shell or set(self.markers) & NOT_RUN or self.is_quick_start:
            return False
        # `streamprim demo` is run (and its output checked) by tests/test_demo.py
        commands = streamprim_commands(self.text)
        return not (commands and all(c[:1] == ["demo"] for c in commands))

    @property
    def background(self) -> bool:
        return "background" in self.markers

    @property
    def is_quick_start(self) -> bool:
        return self.page.name == "README.md" and "python3 -m venv" in self.text


def fenced_blocks(page: Path) -> list[Block]:
    """The fenced code blocks of a Markdown page (``` or ~~~, any indentation)."""
    blocks: list[Block] = []
    lines = page.read_text(encoding="utf-8").splitlines()
    i = 0
    while i < len(lines):
        m = _FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        fence, indent = m["fence"], len(m["indent"])
        words = m["info"].strip().split()
        body: list[str] = []
        j = i + 1
        while j < len(lines):
            close = _FENCE.match(lines[j])
            if close and close["fence"].startswith(fence) and not close["info"].strip():
                break
            body.append(lines[j][indent:] if lines[j][:indent].isspace() else lines[j])
            j += 1
        blocks.append(
            Block(page, i + 1, words[0] if words else "", tuple(words[1:]), "\n".join(body))
        )
        i = j + 1
    return blocks


def streamprim_commands(script: str) -> list[list[str]]:
    """The ``streamprim`` commands of a shell script, without the program name.

    Commands are split at ``;``, ``&``, ``&&``, ``||``, ``|`` and newlines; redirections
    (``> file``, ``2>&1``) and leading ``VAR=value``, ``sudo``, ``exec`` are dropped.
    """
    out: list[list[str]] = []
    for line in script.replace("\\\n", " ").splitlines():
        lexer = shlex.shlex(line, posix=True, punctuation_chars=True)
        lexer.commenters = "#"
        lexer.whitespace_split = True
        try:
            tokens = list(lexer)
        except ValueError:
            continue
        cmd: list[str] = []
        skip_next = False
        for tok in [*tokens, ";"]:
            if skip_next:
                skip_next = False
                continue
            if tok and set(tok) <= set("<>&") and tok not in ("&", "&&"):
                if cmd and cmd[-1].isdigit():
                    cmd.pop()  # the fd of 2> or 1>
                skip_next = True  # the file name, or the fd of >&1
                continue
            if tok in {"&", "&&", ";", "||", "|", ";;", "(", ")"}:
                while cmd and (cmd[0] in ("exec", "sudo", "time") or re.match(r"\w+=", cmd[0])):
                    cmd = cmd[1:]
                if cmd and Path(cmd[0]).name == "streamprim":
                    out.append(cmd[1:])
                cmd = []
            else:
                cmd.append(tok)
    return out


def _blocks() -> list[Block]:
    return [b for page in PAGES for b in fenced_blocks(page)]


def test_every_page_has_been_found() -> None:
    names = {p.name for p in PAGES}
    assert "README.md" in names
    assert "getting-started.md" in names


@pytest.mark.parametrize("block", [b for b in _blocks() if b.is_shell], ids=lambda b: b.where)
def test_every_streamprim_command_in_the_docs_parses(block: Block) -> None:
    parser = build_parser()
    for argv in streamprim_commands(block.text):
        if argv and argv[0] in ("-h", "--help", "--version"):
            continue
        try:
            args = parser.parse_args(argv)
        except SystemExit as exc:
            if exc.code == 0:  # --help somewhere in the command
                continue
            pytest.fail(f"{block.where}: `streamprim {shlex.join(argv)}` does not parse")
        assert getattr(args, "_run", None) is not None, f"{block.where}: no subcommand"


# --------------------------------------------------------------------------- running


@pytest.fixture(scope="session")
def docs_broker(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Mosquitto]:
    require_mosquitto()
    broker = Mosquitto(workdir=tmp_path_factory.mktemp("docs-broker"))
    broker.start()
    try:
        yield broker
    finally:
        broker.stop()


def _env(broker: Mosquitto) -> dict[str, str]:
    env = dict(os.environ)
    bindir = str(Path(sys.executable).parent)
    env["PATH"] = bindir + os.pathsep + env.get("PATH", "")
    env.setdefault("MUJOCO_GL", "egl")
    env["PYTHONUNBUFFERED"] = "1"
    for var in [v for v in env if v.startswith("STREAMPRIM_")]:
        env.pop(var)
    return env


@pytest.fixture(scope="session")
def corpus_dir(tmp_path_factory: pytest.TempPathFactory, docs_broker: Mosquitto) -> Path:
    base = tmp_path_factory.mktemp("docs-corpus")
    res = subprocess.run(
        ["streamprim", "corpus", "--out", "corpus", "--subjects", "2", "--stimuli", "3"],
        cwd=base,
        env=_env(docs_broker),
        capture_output=True,
        text=True,
        timeout=BLOCK_TIMEOUT_S,
    )
    assert res.returncode == 0, f"cannot make the docs' corpus:\n{res.stdout}\n{res.stderr}"
    return base / "corpus"


def _scratch(tmp_path: Path, corpus: Path) -> Path:
    work = tmp_path / "work"
    work.mkdir()
    for name in LINKED:
        if (ROOT / name).exists():
            (work / name).symlink_to(ROOT / name)
    shutil.copytree(corpus, work / "corpus")
    return work


class Background:
    """A ``sh background`` block: started, waited on for its first line, then Ctrl-C'd."""

    def __init__(self, block: Block, script: str, cwd: Path, env: dict[str, str]) -> None:
        self.block = block
        self.proc = subprocess.Popen(
            ["bash", "-c", script],
            cwd=cwd,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        self.lines: list[str] = []
        self.ready = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)
            self.ready.set()
        self.ready.set()

    def wait_ready(self) -> None:
        if not self.ready.wait(READY_TIMEOUT_S):
            self.kill()
            pytest.fail(f"{self.block.where}: no output within {READY_TIMEOUT_S} s")
        if self.proc.poll() is not None and self.proc.returncode != 0:
            self._reader.join(5)
            pytest.fail(
                f"{self.block.where}: background command exited {self.proc.returncode}:\n"
                + "".join(self.lines[-30:])
            )

    def interrupt(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGINT)
        try:
            rc = self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.kill()
            pytest.fail(f"{self.block.where}: did not stop within 30 s of Ctrl-C")
        self._reader.join(5)
        out = "".join(self.lines)
        assert rc in (0, 130), f"{self.block.where}: exit {rc} after Ctrl-C:\n{out[-3000:]}"
        assert "Traceback" not in out, f"{self.block.where}: traceback after Ctrl-C:\n{out}"

    def kill(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)


def _prepare(script: str, broker: Mosquitto) -> str:
    return LOCAL_BROKER.sub(broker.url, script)


def _run_page(page: Path, work: Path, broker: Mosquitto) -> int:
    env = _env(broker)
    ran = 0
    pending: list[Background] = []
    try:
        for block in fenced_blocks(page):
            if not block.runs:
                continue
            script = _prepare(block.text, broker)
            if block.background:
                bg = Background(block, script, work, env)
                bg.wait_ready()
                pending.append(bg)
                ran += 1
                continue
            began = time.monotonic()
            try:
                res = subprocess.run(
                    ["bash", "-e", "-c", script],
                    cwd=work,
                    env=env,
                    capture_output=True,
                    text=True,
                    timeout=BLOCK_TIMEOUT_S,
                )
            except subprocess.TimeoutExpired:
                pytest.fail(f"{block.where}: still running after {BLOCK_TIMEOUT_S} s:\n{script}")
            ran += 1
            print(f"{block.where}: {time.monotonic() - began:.1f} s")  # shown with -s
            if res.returncode != 0:
                pytest.fail(
                    f"{block.where}: exit {res.returncode}\n--- block\n{block.text}\n"
                    f"--- stdout\n{res.stdout[-3000:]}\n--- stderr\n{res.stderr[-3000:]}"
                )
            while pending:
                began = time.monotonic()
                pending.pop().interrupt()
                print(f"  stopping a background block: {time.monotonic() - began:.1f} s")
        while pending:
            pending.pop().interrupt()
    finally:
        for bg in pending:
            bg.kill()
    return ran


RUNNABLE_PAGES = [p for p in PAGES if any(b.runs for b in fenced_blocks(p))]


@pytest.mark.broker
@pytest.mark.parametrize("page", RUNNABLE_PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_the_commands_of_each_page_run(
    page: Path, tmp_path: Path, docs_broker: Mosquitto, corpus_dir: Path
) -> None:
    work = _scratch(tmp_path, corpus_dir)
    assert _run_page(page, work, docs_broker) > 0


_LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


def test_the_index_links_every_page_and_every_link_resolves() -> None:
    index = ROOT / "docs" / "README.md"
    text = index.read_text(encoding="utf-8")
    linked = set(_LINK.findall(text))
    for page in sorted((ROOT / "docs").glob("*.md")):
        if page.name != "README.md":
            assert page.name in linked, f"docs/README.md does not link {page.name}"
    for page in PAGES:
        for target in _LINK.findall(page.read_text(encoding="utf-8")):
            if "://" in target or target.startswith("mailto:"):
                continue
            path = (page.parent / target).resolve()
            assert path.exists(), f"{page.relative_to(ROOT)}: broken link {target}"
