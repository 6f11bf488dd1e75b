"""Which compiled modules run: ``CGVF_CORE=auto|c|python``.

setup.py builds each C module (``cgvf/_core.c``: the agents' integrator; ``swarm/_wire.c``: their
receive shortcut) where a C compiler is found, and leaves it out otherwise. Each has a pure
Python reference it is held to by the tests. ``CGVF_CORE`` chooses for all of them: ``auto``
(default) the compiled module where it was built, ``c`` it or an error, ``python`` the Python
reference (a bench's before, a test of the reference).
"""

from __future__ import annotations

import importlib
import os
from types import ModuleType


def load(name: str) -> ModuleType | None:
    """The compiled module ``name`` (``"cgvf._core"``), or None for its Python reference."""
    choice = os.environ.get("CGVF_CORE", "auto")
    if choice not in ("auto", "c", "python"):
        raise ValueError(f"CGVF_CORE={choice!r}: expected auto, c or python")
    if choice == "python":
        return None
    try:
        return importlib.import_module(name)
    except ImportError as exc:
        if choice == "c":
            raise ImportError(f"CGVF_CORE=c, but {name} is not built ({exc}): reinstall with a C compiler") from exc
        return None
