"""Lazy re-exports for package ``__init__`` files (PEP 562).

A package lists ``name -> defining module``; the module is imported on first access, so importing
the package (and the ``defog`` command line, which only needs argument parsers) stays cheap.
"""
from __future__ import annotations

import importlib
import sys


def lazy_exports(package: str, exports: dict[str, str]):
    """Return ``(__getattr__, __dir__)`` for ``package`` re-exporting ``exports`` lazily."""

    def __getattr__(name: str):
        if name in exports:
            return getattr(importlib.import_module(exports[name], package), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__():
        return sorted(set(vars(sys.modules[package])) | set(exports))

    return __getattr__, __dir__
