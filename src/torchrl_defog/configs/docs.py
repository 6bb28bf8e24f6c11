"""The text of :class:`~torchrl_defog.configs.RunConfig`'s fields, for help strings.

Each field's documentation is the string literal under it in the class body (an attribute
docstring, as Sphinx reads it); :func:`field_docs` returns its first sentence as plain text.

Examples:
    >>> from torchrl_defog.configs import field_docs
    >>> field_docs()["steps"]
    'Main-stage gradient steps.'
"""
from __future__ import annotations

import ast
import functools
import inspect
import re
from typing import Dict

__all__ = ["field_docs"]

_ROLE = re.compile(r":[a-z]+:`~?(?:[\w.]+\.)?([^`]+)`")  # :class:`~torchrl_defog.X` -> X


def _plain(text: str) -> str:
    text = " ".join(text.split())
    text = _ROLE.sub(r"\1", text).replace("``", "")
    m = re.search(r"(?<!e\.g)(?<!i\.e)\.(\s|$)", text)
    return text[: m.start() + 1] if m else text


@functools.lru_cache(maxsize=None)
def field_docs(cls=None) -> Dict[str, str]:
    """``{field: first sentence of its docstring}`` for the dataclass ``cls`` (default
    :class:`~torchrl_defog.configs.RunConfig`); a field without a docstring is left out."""
    if cls is None:
        from .run import RunConfig as cls
    body = ast.parse(inspect.getsource(cls)).body[0].body
    out = {}
    for node, after in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and isinstance(after, ast.Expr)
                and isinstance(after.value, ast.Constant) and isinstance(after.value.value, str)):
            out[node.target.id] = _plain(after.value.value)
    return out
