"""numpy imported where it is first used, not where a module is imported.

The modules an agent process imports (``cgvf.law``, ``cgvf.networked``, ``cgvf.surfaces``, ...)
hold the paper's mathematics for N robots in numpy, and the float paths one robot's tick runs
on. An agent of the paper's case runs only the float paths, and numpy was 12.5 MiB of its
RSS (bench/README.md, "An agent without numpy"): in those modules ``np`` is
``numpy_on_first_use(globals())``, which stands for numpy until some function reads an
attribute of it. Then numpy is imported, and every module waiting for it gets numpy itself as
its ``np``, so code that uses numpy pays for the stand-in once, not per call.

A module that uses numpy at its top level (an array constant, a default argument) imports it
there as usual; this is for modules whose numpy is all inside functions.
"""

from __future__ import annotations

import sys
import threading
from typing import Any

_lock = threading.Lock()
_waiting: list[dict[str, Any]] = []


def _import_numpy() -> Any:
    import numpy  # the import system's lock makes a concurrent first use import it once

    with _lock:
        for namespace in _waiting:
            if namespace.get("np") is _NUMPY:
                namespace["np"] = numpy
        _waiting.clear()
    return numpy


class _NotYetImported:
    """numpy's stand-in: reading any attribute imports numpy (``_import_numpy``)."""

    __slots__ = ()

    def __getattr__(self, name: str) -> Any:
        return getattr(_import_numpy(), name)

    def __repr__(self) -> str:
        return "<numpy, imported at its first use>"


_NUMPY = _NotYetImported()


def numpy_on_first_use(namespace: dict[str, Any]) -> Any:
    """What a module binds as ``np``: numpy if it is imported already, else its stand-in.

    ``namespace`` is the module's ``globals()``; its ``np`` becomes numpy at numpy's first use
    by any waiting module.
    """
    numpy = sys.modules.get("numpy")
    if numpy is not None:
        return numpy
    with _lock:
        _waiting.append(namespace)
    return _NUMPY


def numpy_imported() -> bool:
    """Whether this process has imported numpy (the agents' exit line reports it)."""
    return "numpy" in sys.modules
