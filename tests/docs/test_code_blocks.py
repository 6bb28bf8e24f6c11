"""Every ```python block of README.md and docs/ runs as written, each in a fresh interpreter.

A block that reads the Hopper medium dataset loads ``defog/hopper/medium-v0`` as a reader would
after ``defog collect --env hopper --level medium``: the test runs that command first (``--tiny``,
a few hundred steps) into the ``MINARI_DATASETS_PATH`` the blocks run with. A block runs in an
empty folder of its own, so one that writes files (a checkpoint, a plot) leaves nothing behind.
Code shown on the site that needs more than that (a trained checkpoint, a whole script) is a
``literalinclude`` of a file CI runs, not a ```python block.

Each block runs in a process of its own with an empty namespace, forked from one that has
already imported torch, TorchRL and the package, so that only their import time (several seconds
a process) is shared: a name the block does not define or import is still a ``NameError``.
"""
from __future__ import annotations

import io
import multiprocessing
import os
import re
import textwrap
import tokenize
import traceback
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
#: pages whose code the site or the repository shows (built and generated folders excluded)
SKIP = ("docs/_build", "docs/api", "docs/tutorials")
FENCE = re.compile(r"^(?P<indent>[ \t]*)```(?P<lang>[\w{}-]*)[^\n]*\n(?P<body>.*?)^(?P=indent)```[ \t]*$",
                   re.S | re.M)
MAX_LINE = 88


def markdown_pages() -> list:
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
    return [p for p in pages if not str(p.relative_to(ROOT)).startswith(SKIP)]


def code_blocks(languages=("python",)) -> list:
    """``(page, line, language, code)`` of every fenced block in ``languages``."""
    out = []
    for page in markdown_pages():
        text = page.read_text()
        for m in FENCE.finditer(text):
            if m.group("lang") in languages:
                line = text.count("\n", 0, m.start()) + 1
                body = textwrap.dedent(m.group("body"))
                out.append((page.relative_to(ROOT).as_posix(), line, m.group("lang"), body))
    return out


PYTHON_BLOCKS = code_blocks()


@pytest.fixture(scope="module")
def minari_root(tmp_path_factory):
    from torchrl_defog.cli import main

    root = tmp_path_factory.mktemp("minari")
    assert main(["collect", "--env", "hopper", "--level", "medium", "--tiny", "--out", str(root),
                 "--no-progress"]) in (0, None)
    return root


def test_blocks_are_found():
    # the collector sees the blocks of the README and of the guides (an indented one included)
    pages = {page for page, *_ in PYTHON_BLOCKS}
    assert "README.md" in pages and "docs/guides/frame_dropping.md" in pages
    assert len(PYTHON_BLOCKS) >= 8


def _preload() -> None:
    # what nearly every block imports, once in the parent (the children inherit it)
    import torchrl.envs  # noqa: F401
    import torchrl.objectives  # noqa: F401
    import torchrl.trainers  # noqa: F401

    import torchrl_defog.data  # noqa: F401
    import torchrl_defog.modules  # noqa: F401


def _run_block(code: str, name: str, cwd: str, env: dict, report: str) -> None:
    os.chdir(cwd)
    os.environ.update(env)
    try:
        exec(compile(code, name, "exec"), {"__name__": "__main__"})  # noqa: S102 - the docs' own code
    except BaseException:  # noqa: BLE001 - every failure is the block's, reported to the test
        Path(report).write_text(traceback.format_exc())
        os._exit(1)
    os._exit(0)


@pytest.mark.parametrize("page, line, lang, code", PYTHON_BLOCKS, ids=[f"{p}:{n}" for p, n, *_ in PYTHON_BLOCKS])
def test_python_block_runs_as_written(page, line, lang, code, minari_root, tmp_path):
    placeholders = [tok.start[0] for tok in tokenize.generate_tokens(io.StringIO(code).readline)
                    if tok.type == tokenize.OP and tok.string in ("...", "..")]
    assert not placeholders, f"{page}:{line}: a placeholder (...) on block line(s) {placeholders}"
    _preload()
    report = tmp_path / "traceback.txt"
    env = {"MINARI_DATASETS_PATH": str(minari_root), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    child = multiprocessing.get_context("fork").Process(
        target=_run_block, args=(code, f"{page}:{line}", str(tmp_path), env, str(report)))
    child.start()
    child.join(timeout=300)
    if child.is_alive():
        child.kill()
        pytest.fail(f"{page}:{line} did not finish in 300 s")
    error = report.read_text() if report.exists() else f"exit code {child.exitcode}"
    assert child.exitcode == 0, f"{page}:{line} fails as written:\n{error[-3000:]}"


def test_code_lines_fit_the_page():
    """Code on the site is wrapped at the source: no line of a code block, a tutorial or an
    example script is longer than 88 characters, so that none scrolls sideways
    (docs/check_pages.py checks it in a browser)."""
    long = [f"{page}:{line + i}: {len(text)} characters" for page, line, lang, code in code_blocks(
        languages=("python", "bash", "yaml", "text", "", "bibtex", "console"))
        if page != "README.md" for i, text in enumerate(code.splitlines(), start=1) if len(text) > MAX_LINE]
    # the scripts the site shows whole: the tutorials and the examples
    for script in sorted([*(ROOT / "tutorials").glob("*.py"), *(ROOT / "examples").glob("*.py")]):
        long += [f"{script.relative_to(ROOT)}:{n}: {len(text)} characters"
                 for n, text in enumerate(script.read_text().splitlines(), start=1) if len(text) > MAX_LINE]
    assert not long, "code lines over 88 characters:\n" + "\n".join(long)
