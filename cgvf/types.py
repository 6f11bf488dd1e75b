"""Array aliases used across the package, so shapes are named once.

They are for type checkers: at run time each is ``Any``, so that importing them imports no numpy
(an agent of the paper's case never does; ``cgvf.lazy``). Every module using them has
``from __future__ import annotations``, where annotations are not evaluated.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, TypeAlias

if TYPE_CHECKING:
    import numpy as np
    import numpy.typing as npt

    FloatArray: TypeAlias = npt.NDArray[np.float64]
    IntArray: TypeAlias = npt.NDArray[np.intp]
    BoolArray: TypeAlias = npt.NDArray[np.bool_]
else:
    FloatArray = IntArray = BoolArray = Any
