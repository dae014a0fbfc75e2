"""The documentation: README's Python blocks run as written, the docs site builds with
``mkdocs build --strict``, no text points at things that are not in the repository, every
relative link and path in README exists, and README stays a short product page."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
MAX_README_LINES = 250

#: The comment that marks README's paper-mesh block (one relaxation of the 812-bead shell).
PAPER_MESH_MARK = "<!-- test_docs: paper-mesh block"
#: Seconds the paper-mesh block may take here; it takes about 10 s on a 2-core CPU.
PAPER_MESH_BUDGET_S = 90

_FENCE = re.compile(r"^```([\w+-]*)[^\n]*\n(.*?)^```\s*$", re.S | re.M)


def _readme() -> str:
    return README.read_text(encoding="utf-8")


def _python_blocks(text: str) -> list[tuple[str, bool]]:
    """Every ```python block of ``text`` in order, with whether it is the marked
    paper-mesh block (the first block after the mark)."""
    mark = text.find(PAPER_MESH_MARK)
    blocks, marked = [], False
    for m in _FENCE.finditer(text):
        if m.group(1) != "python":
            continue
        is_marked = mark >= 0 and not marked and m.start() > mark
        marked = marked or is_marked
        blocks.append((m.group(2), is_marked))
    return blocks


_RUNNER = r'''
import json, sys, time, traceback
blocks = json.load(open(sys.argv[1]))
namespace = {"__name__": "__main__"}
for i, source in enumerate(blocks):
    t0 = time.perf_counter()
    try:
        exec(compile(source, f"<README.md python block {i + 1}>", "exec"), namespace)
    except BaseException:
        traceback.print_exc()
        print(f"README python block {i + 1} failed", file=sys.stderr)
        sys.exit(1)
    print(f"@@block {i + 1} {time.perf_counter() - t0:.2f} s", flush=True)
    if "batch" in namespace and "@@classes" not in namespace:
        # The quickstart's batch, with the mesh of the block that made it.
        import adhesive_shell as a
        b = namespace["batch"]
        namespace["@@classes"] = [a.observe(b[k], namespace["mesh"])["shape_class"]
                                  for k in range(len(b.E_tot))]
        print("@@classes " + json.dumps(namespace["@@classes"]), flush=True)
'''


def test_readme_python_blocks_run_as_written(tmp_path):
    """Every ```python block of README.md, in order, in one namespace, in a fresh
    interpreter (each block sets float64 itself where it needs it), in an empty
    working directory; the marked paper-mesh block among them."""
    blocks = _python_blocks(_readme())
    assert blocks, "README.md has no ```python block"
    marked = [i for i, (_, m) in enumerate(blocks) if m]
    assert marked, f"README.md has no python block after the mark {PAPER_MESH_MARK!r}"
    (tmp_path / "blocks.json").write_text(json.dumps([src for src, _ in blocks]))
    (tmp_path / "runner.py").write_text(_RUNNER)
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT) + os.pathsep
               + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "runner.py", "blocks.json"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, (proc.stdout[-3000:] + "\n" + proc.stderr[-6000:])
    times = dict(re.findall(r"^@@block (\d+) ([\d.]+) s$", proc.stdout, re.M))
    assert len(times) == len(blocks), proc.stdout
    seconds = float(times[str(marked[0] + 1)])
    assert seconds < PAPER_MESH_BUDGET_S, \
        f"the paper-mesh block took {seconds:.0f} s; keep it to one short relaxation"
    # The quickstart's batch prints the classes its comment states.
    stated = re.search(r"for i in range\(3\)\]\)\s+#\s*([a-d](?:, [a-d])*)\s*$", _readme(), re.M)
    got = re.search(r"^@@classes (.*)$", proc.stdout, re.M)
    assert stated and got, "README's quickstart batch and its stated classes"
    assert json.loads(got.group(1)) == stated.group(1).split(", "), (got.group(1), stated.group(1))


def test_docs_build_strict(tmp_path):
    """``mkdocs build --strict``: every page of the nav exists, every link between
    pages resolves, every ``::: module`` directive finds its module, and no
    docstring is malformed. (mkdocs and its plugins are in the test extra.)"""
    if importlib.util.find_spec("mkdocs") is None:
        pytest.skip("mkdocs is not installed: pip install '.[docs]' (it is in the test extra)")
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file",
         str(ROOT / "mkdocs.yml"), "--site-dir", str(tmp_path / "site")],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    log = proc.stdout + proc.stderr
    problems = [line for line in log.splitlines() if line.startswith(("WARNING", "ERROR"))]
    assert proc.returncode == 0, "\n".join(problems) or log[-6000:]
    assert (tmp_path / "site" / "index.html").exists()
    for notebook in sorted((ROOT / "notebooks").glob("*.ipynb")):
        assert (tmp_path / "site" / "notebooks" / notebook.stem / "index.html").exists(), \
            f"{notebook.name} was not rendered"


# Assembled so that this file does not match its own pattern.
_STALE = re.compile("|".join([r"issue [0-9]+", "SPEC" + " section", "this" + " session",
                              "work" + " item"]), re.I)
#: Studies' reports are dated run logs; they may say what they were run for.
_LOGS = re.compile(r"^studies/[^/]+/report[^/]*\.md$")
_SKIP_DIRS = {".git", ".venv", "venv", "site", "__pycache__", ".pytest_cache", ".cache",
              "node_modules", "build", "dist"}


def _text_files():
    """Tracked and untracked (not ignored) files, by git when there is one, else a walk."""
    git = shutil.which("git")
    if git and (ROOT / ".git").exists():
        proc = subprocess.run([git, "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                              cwd=ROOT, capture_output=True)
        if proc.returncode == 0:
            return [p for p in proc.stdout.decode().split("\0") if p]
    out = []
    for folder, dirs, files in os.walk(ROOT):
        dirs[:] = [d for d in dirs if d not in _SKIP_DIRS and not d.endswith(".egg-info")]
        out += [os.path.relpath(os.path.join(folder, f), ROOT).replace(os.sep, "/")
                for f in files]
    return out


def test_no_references_to_things_outside_the_repository():
    """No text names an issue tracker number, a specification section or a working
    session that a reader of this repository cannot see (studies' dated run logs
    excepted)."""
    hits = []
    for rel in _text_files():
        if _LOGS.match(rel):
            continue
        path = ROOT / rel
        if not path.is_file() or path.is_symlink():
            continue
        data = path.read_bytes()
        if b"\0" in data[:8192]:
            continue  # binary
        text = data.decode("utf-8", errors="replace")
        for n, line in enumerate(text.splitlines(), 1):
            m = _STALE.search(line)
            if m:
                hits.append(f"{rel}:{n}: {m.group(0)!r}: {line.strip()[:120]}")
    assert not hits, "stale references:\n" + "\n".join(hits[:50])


_LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
_INLINE_CODE = re.compile(r"`([^`\n]+)`")
_PATHLIKE = re.compile(r"^\.?[\w.-]+(/[\w.*-]+)*/?$")


def _prose(text: str) -> str:
    """README without its fenced code blocks (commands there name outputs, not files)."""
    return _FENCE.sub("", text)


def test_readme_relative_links_and_paths_exist():
    """Every relative link and image of README.md, and every inline-code path that
    starts at a top-level entry of the repository, exists."""
    prose = _prose(_readme())
    missing = []
    for target in _LINK.findall(prose):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            continue  # a URL or an anchor of this page
        path = target.split("#", 1)[0]
        if path and not (ROOT / path).exists():
            missing.append(f"link {target}")
    top = {p.name for p in ROOT.iterdir()}
    for code in _INLINE_CODE.findall(prose):
        if "/" not in code or not _PATHLIKE.match(code) or code.split("/", 1)[0] not in top:
            continue
        if "*" in code:
            if not list(ROOT.glob(code)):
                missing.append(f"path {code}")
        elif not (ROOT / code).exists():
            missing.append(f"path {code}")
    assert not missing, "README.md names what is not in the repository:\n" + "\n".join(missing)


def test_readme_headline_table_is_the_committed_one():
    """The paper-against-ours table in README.md is docs/results/table.md, as
    ``adhesive-shell reproduce --out docs/results`` wrote it."""
    table = (ROOT / "docs" / "results" / "table.md").read_text(encoding="utf-8").strip()
    assert table in _readme(), ("README.md's headline table differs from docs/results/table.md; "
                                "copy the file's table into README.md")


def test_readme_is_short():
    lines = _readme().count("\n") + (not _readme().endswith("\n"))
    assert lines <= MAX_README_LINES, \
        f"README.md has {lines} lines (at most {MAX_README_LINES}); move detail into docs/"
