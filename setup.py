"""The one thing pyproject.toml cannot say: the optional compiled core (cgvf/_core.c).

``optional=True``: where no C compiler is found (the slim Docker image), the install goes on
without it and every agent runs the pure Python path it mirrors (``cgvf.networked.core_name()``
says which one runs). -ffp-contract=off: no multiply-add is fused, so the C arithmetic is the
Python arithmetic operation for operation.
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "cgvf._core",
            ["cgvf/_core.c"],
            optional=True,
            extra_compile_args=["-O2", "-ffp-contract=off"],
        )
    ]
)
