"""The count of the misuse suite in docs/guides/safety.md is the suite's, and its table lists every test."""
from __future__ import annotations

import re
from pathlib import Path

HERE = Path(__file__).parent
DOC = HERE.parents[1] / "docs" / "guides" / "safety.md"


def _tests() -> list:
    names = []
    for path in sorted(HERE.glob("test_*.py")):
        if path.name != Path(__file__).name:
            names += re.findall(r"^def (test_\w+)\(", path.read_text(), flags=re.M)
    return names


def test_safety_guide_counts_and_lists_the_misuse_suite():
    text = DOC.read_text()
    count = re.search(r"\*\*(\d+) ways\*\*", text)
    assert count is not None, "docs/guides/safety.md: no '**N ways**' count of the misuse suite"
    names = _tests()
    assert len(names) == len(set(names)) and int(count.group(1)) == len(names)
    listed = re.findall(r"\| `(test_\w+)` \|$", text, flags=re.M)
    assert sorted(listed) == sorted(names)
