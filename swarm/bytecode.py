"""The project's own bytecode, compiled once for every process of a run.

``pip install -e`` (how ``make venv`` installs this project) byte-compiles nothing of it, and with
``PYTHONDONTWRITEBYTECODE`` set (as in some CI images and sandboxes) no process writes what it
compiled: every agent, bridge and recorder then compiles every module it imports from source at
start-up, and keeps the compiler's leftovers in its heap. The launcher calls
:func:`ensure_bytecode` before it starts its children: ``compileall`` writes the ``__pycache__``
files the import system would have written (it does not consult ``PYTHONDONTWRITEBYTECODE``;
``PYTHONPYCACHEPREFIX`` is honoured), and only for sources newer than their bytecode, so a second
run costs a stat per module. What it saves per process: bench/README.md, "Bytecode".
"""

from __future__ import annotations

import compileall
import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("agent", "bridge", "cgvf", "lab", "recorder", "simhost", "swarm", "target")
"""The project's import packages (pyproject.toml ``[tool.setuptools.packages.find]``)."""


def ensure_bytecode(root: Path = ROOT) -> bool:
    """Compile the sources of :data:`PACKAGES` under ``root`` whose bytecode is missing or stale;
    True when every one is now cached. A package directory this user cannot write (a read-only
    install) is skipped, never an error: its processes compile in memory, as they did."""
    ok = True
    for name in PACKAGES:
        directory = root / name
        if not directory.is_dir():
            continue
        if not os.access(directory, os.W_OK):
            ok = False
            continue
        try:
            ok = bool(compileall.compile_dir(directory, quiet=2, workers=1)) and ok
        except OSError:
            ok = False
    return ok
