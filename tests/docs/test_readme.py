"""A README that is run (issue 19, item 6): every shell command and Python
block of README.md and the package READMEs, as written, in order, in a fresh
working directory, so that the READMEs cannot drift from the code.

What the test changes, and only this:
- ``WAM_QUICK=1`` caps the counts of the commands that train or evaluate for
  minutes (``wam_env.cli_args.quick``: they say on stderr what they capped);
- ``WAM_GAD_URL`` points the default grasp database at the working directory;
- ``.venv/bin/`` and ``scripts/`` are this checkout's, and ``make demo`` runs
  its recipe with the install taken as done (``make -o``): the suite runs in
  that venv, so rebuilding it would pull it from under the suite;
- a command the README says runs until Ctrl-C (``wam lab-emulate``) runs in
  the background while the later snippets use the addresses it prints in
  place of the README's names for them (WAMD, HAND, NATNET), and gets its
  Ctrl-C at the end; so do ``wam hand-can-emulator`` and ``wam db serve``.

``make test`` is the one command not run: it is what runs this test."""

from __future__ import annotations

import os
import queue
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
VENV_BIN = Path(sys.executable).parent
DOCS = ("README.md", "datasets/wam_gad/README.md", "bridge/wam_bridge/hand/README.md", "bridge/wam_bridge/data/README.md",
        "wam_env/identification/README.md", "control/fuzz/README.md",
        "control/python/wam_description/objects/README.md")
NOT_RUN = {("make", "test"): "it runs this test"}
# commands that run until Ctrl-C, and the labels of the lines whose addresses later snippets use
# (none: ready once it prints its first line)
SERVERS = {"lab-emulate": {"WAMD": "wamd commands", "HAND": "BarrettHand", "NATNET": "NatNet server"},
           "hand-can-emulator": {}, "serve": {}}
TIMEOUT_S = 900


@dataclass(frozen=True)
class Snippet:
    doc: str
    line: int
    lang: str            # "bash" or "python"
    text: str

    @property
    def id(self) -> str:
        return f"{self.doc}:{self.line}"


def snippets(doc: str) -> list[Snippet]:
    """The ```bash and ```python blocks of a markdown file, in order."""
    out, lang, start, body = [], None, 0, []
    for i, line in enumerate((ROOT / doc).read_text().splitlines(), 1):
        fence = re.match(r"^```(\w*)\s*$", line)
        if fence and lang is None:
            lang, start, body = fence.group(1), i, []
        elif fence:
            if lang in ("bash", "sh", "python"):
                out.append(Snippet(doc, start, "python" if lang == "python" else "bash", "\n".join(body) + "\n"))
            lang = None
        elif lang is not None:
            body.append(line)
    return out


def shell_commands(text: str) -> list[list[str]]:
    """A shell block's commands as argument lists: continuation lines joined,
    comments dropped (the README's commands use no pipes or redirections)."""
    joined = re.sub(r"\\\n", " ", text)
    return [words for line in joined.splitlines() if (words := shlex.split(line, comments=True))]


ALL = [s for doc in DOCS for s in snippets(doc)]


@dataclass
class Session:
    """One README's snippets run so far, their working directory and what
    the running servers printed."""

    cwd: Path
    env: dict[str, str]
    done: set[str] = field(default_factory=set)
    names: dict[str, str] = field(default_factory=dict)
    servers: list[subprocess.Popen] = field(default_factory=list)
    server_output: list[str] = field(default_factory=list)   # every line the servers printed (wamd's log too)

    def argv(self, words: list[str]) -> list[str]:
        out = []
        for w in words:
            w = self.names.get(w, w)
            if w.startswith(".venv/bin/"):
                w = str(VENV_BIN / w.removeprefix(".venv/bin/"))
            elif w.startswith("scripts/") or ("/" in w and not w.startswith("/") and (ROOT / w).is_file()
                                               and not (self.cwd / w).exists()):
                w = str(ROOT / w)           # a file of the repository the README names (a script, an example)
            out.append(w)
        if out[:1] == ["make"]:
            out[1:1] = ["-C", str(ROOT), "--no-print-directory", "-o", ".venv/.installed", "-o", ".venv/.deps",
                        "-o", ".venv/bin/python", "-o", ".venv/.browser"]
        return out

    def run(self, snippet: Snippet) -> None:
        self.done.add(snippet.id)           # tried once: a failure is its own test's, not its followers'
        if snippet.lang == "python":
            self._python(snippet)
        else:
            for words in shell_commands(snippet.text):
                if tuple(words) in NOT_RUN:
                    continue
                server = next((s for s in SERVERS if s in words), None)
                if server:
                    self._start(self.argv(words), SERVERS[server])
                else:
                    self._check(subprocess.run(self.argv(words), cwd=self.cwd, env=self.env, capture_output=True,
                                               text=True, timeout=TIMEOUT_S), " ".join(words))

    def _python(self, snippet: Snippet) -> None:
        text = snippet.text
        # an assignment of the README's names for printed addresses takes the printed ones
        for m in re.finditer(r"^(\w+(?:, \w+)*) = (.*?)(\s+#.*)?$", text, re.M):
            targets = m.group(1).split(", ")
            if all(t in self.names for t in targets):
                values = ", ".join(repr(self.names[t]) for t in targets)
                text = text.replace(m.group(0), f"{m.group(1)} = {values}")
        path = self.cwd / f"snippet_{Path(snippet.doc).parent.name or 'top'}_{snippet.line}.py"
        path.write_text(text)
        self._check(subprocess.run([str(VENV_BIN / "python"), str(path)], cwd=self.cwd, env=self.env,
                                   capture_output=True, text=True, timeout=TIMEOUT_S), f"{snippet.id} (python)")

    def _start(self, argv: list[str], labels: dict[str, str]) -> None:
        proc = subprocess.Popen(argv, cwd=self.cwd, env=self.env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True, start_new_session=True)
        self.servers.append(proc)
        lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=lambda: [(lines.put(x), self.server_output.append(x)) for x in proc.stdout],
                         daemon=True).start()
        seen, deadline = [], time.monotonic() + 180
        while set(labels) - set(self.names) or not seen:
            try:
                line = lines.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                pytest.fail(f"{' '.join(argv)} printed no {sorted(set(labels) - set(self.names))} line within "
                            f"180 s; it printed:\n{''.join(seen)}")
            seen.append(line)
            for name, label in labels.items():
                m = re.match(rf"\s*{re.escape(label)}\s*:\s*(\S+)", line)
                if m:
                    self.names[name] = m.group(1)
            if proc.poll() is not None and lines.empty():
                pytest.fail(f"{' '.join(argv)} exited ({proc.returncode}):\n{''.join(seen)}")

    def _check(self, result: subprocess.CompletedProcess, what: str) -> None:
        servers = "".join(self.server_output[-30:])
        said = f"\nthe servers printed:\n{servers}" if servers else ""
        assert result.returncode == 0, f"{what} exited {result.returncode}:\n{result.stdout[-3000:]}\n" \
                                       f"{result.stderr[-3000:]}{said}"
        assert "Traceback (most recent call last)" not in result.stderr, f"{what}:\n{result.stderr[-3000:]}"

    def stop(self) -> None:
        for proc in self.servers:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)          # "Ctrl-C stops it"
                try:
                    proc.wait(timeout=60)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait()


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    made: dict[str, Session] = {}

    def session(doc: str) -> Session:
        if doc not in made:
            cwd = tmp_path_factory.mktemp("readme")
            made[doc] = Session(cwd, dict(os.environ, WAM_QUICK="1", WAM_GAD_URL=f"sqlite:///{cwd / 'gad.sqlite'}",
                                          PYTHONUNBUFFERED="1", MPLBACKEND="Agg"))
        return made[doc]

    yield session
    for s in made.values():
        s.stop()


def test_every_readme_in_the_tree_is_run():
    # hidden folders (.venv, .pytest_cache, ...) and build products are not ours
    found = {str(p.relative_to(ROOT)) for p in ROOT.rglob("README.md")
             if not any(part.startswith(".") or part in {"build", "node_modules", "out", "runs"}
                        for part in p.relative_to(ROOT).parts)}
    assert found == set(DOCS)
    assert len([s for s in ALL if s.doc == "README.md"]) >= 9


@pytest.mark.parametrize("snippet", ALL, ids=[s.id for s in ALL])
def test_snippet_runs_as_written(snippet, sessions):
    session = sessions(snippet.doc)
    for earlier in ALL:                          # what it builds on, when run alone
        if earlier is snippet:
            break
        if earlier.doc == snippet.doc and earlier.id not in session.done:
            session.run(earlier)
    session.run(snippet)
