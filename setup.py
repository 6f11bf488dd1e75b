"""The one thing pyproject.toml cannot say: the optional compiled modules (cgvf/_core.c, the
agents' integrator; swarm/_wire.c, their receive shortcut).

``optional=True``: where no C compiler is found, the install goes on without them and every agent
runs the pure Python paths they mirror (``cgvf.networked.core_name()`` says which one runs;
``CGVF_CORE``, cgvf/compiled.py, chooses). -ffp-contract=off: no multiply-add is fused, so the C
arithmetic is the Python arithmetic operation for operation.
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "cgvf._core",
            ["cgvf/_core.c"],
            optional=True,
            extra_compile_args=["-O2", "-ffp-contract=off"],
        ),
        Extension("swarm._wire", ["swarm/_wire.c"], optional=True, extra_compile_args=["-O2"]),
    ]
)
