"""The documentation: the README's example runs, the API reference covers every subpackage, and
the site's Markdown links point at files that exist (the build itself runs in CI with -W)."""
from __future__ import annotations

import ast
import re
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[2]


def test_readme_ten_line_example_runs(tmp_path, monkeypatch):
    from torchrl_defog.datasets import generate_dataset

    generate_dataset("hopper", "medium", steps=300, out=tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    text = (ROOT / "README.md").read_text()
    block = re.search(r"## In ten lines\n\n```python\n(.*?)```", text, re.S).group(1)
    assert len([line for line in block.splitlines() if line.strip()]) <= 10
    ns: dict = {}
    exec(compile(block, "README.md", "exec"), ns)  # noqa: S102 - the project's own README
    # random actions can end a Hopper episode within 10 steps: reset and go on, from a fixed seed
    ns["env"].set_seed(0)
    spans = ns["env"].rollout(10, break_when_any_done=False)["drop_span"].squeeze(-1)
    assert spans.shape == (10,) and spans[0] == 0
    batch = ns["rb"].sample()
    assert batch.batch_size == torch.Size([64, 20])
    assert {"observation", "return_to_go", "drop_span", "action"} <= set(batch.keys())


def test_readme_is_a_front_page():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 150
    assert "issue" not in text.lower()
    first = text.splitlines()[:8]
    assert any("defog quickstart" in line for line in first) and any("pytest" in line for line in first)


def _conf_groups():
    tree = ast.parse((ROOT / "docs" / "conf.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", None) == "API_GROUPS":
            return ast.literal_eval(node.value)
    raise AssertionError("docs/conf.py has no API_GROUPS")


def test_api_reference_covers_every_public_subpackage():
    listed = {m for *_, modules in _conf_groups() for m in modules}
    pkg = ROOT / "src" / "torchrl_defog"
    subpackages = {f"torchrl_defog.{p.parent.name}" for p in pkg.glob("*/__init__.py")
                   if "__all__" in p.read_text() and p.parent.name not in ("hydra",)} | {"torchrl_defog.hydra"}
    assert subpackages <= listed, f"not in the API reference: {sorted(subpackages - listed)}"


def test_markdown_links_resolve():
    """Every relative link points at a file in the tree, or at an API page the build writes
    (``docs/api/index.rst`` and one page per ``API_GROUPS`` entry of ``docs/conf.py``), so that
    it holds on a fresh clone before any ``sphinx-build``."""
    api = ROOT / "docs" / "api"
    generated = {api / "index.rst"} | {api / f"{slug}.rst" for slug, *_ in _conf_groups()}
    pages = [ROOT / "README.md", ROOT / "RESULTS.md", *sorted((ROOT / "docs").rglob("*.md"))]
    broken = []
    for page in pages:
        if "_build" in page.parts or "probe_hcmr" in page.parts:
            continue
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text()):
            if "://" in target or target.startswith("mailto:"):
                continue
            path = (page.parent / target).resolve()
            if not path.exists() and path not in generated:
                broken.append(f"{page.relative_to(ROOT)} -> {target}")
    assert not broken, broken
