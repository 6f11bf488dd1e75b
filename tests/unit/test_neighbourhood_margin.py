"""The liveness margin of the cell blocks (agent/neighbourhood.py, docs/NETWORKED.md section 5), pure.

Whatever the side L, the block a robot hears covers ``R + margin`` around any point of its cell, so
that a robot outside it must close the margin before it is within R (the condition
``s L >= R + 2 v D``). A smaller side hears a wider block rather than a thinner margin.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.neighbourhood import LIVENESS_MARGIN_RADII, CellScheme, block, cell_of, covered_radius

R = 0.6


@pytest.mark.parametrize("side_in_r", [2.0, 1.0, 2.0 / 3.0, 0.5, 0.3])
def test_every_side_keeps_the_margin_around_any_point_of_the_cell(side_in_r: float) -> None:
    side = side_in_r * R
    scheme = CellScheme("m", 0, side, R, 5.0)
    reach = R * (1.0 + LIVENESS_MARGIN_RADII)
    assert scheme.span * side >= reach - 1e-12
    assert (scheme.span - 1) * side < reach - 1e-12  # and no wider than it must be
    rng = np.random.default_rng(3)
    for point in rng.uniform(-4, 4, (100, 2)):
        cell = cell_of(point, side)
        assert covered_radius(point, cell, side, scheme.span) >= reach - 1e-12
        heard = set(block(cell, scheme.span))
        for angle in np.linspace(0, 2 * math.pi, 24, endpoint=False):
            near = point + 0.999 * reach * np.array([math.cos(angle), math.sin(angle)])
            assert cell_of(near, side) in heard


def test_the_spans_of_the_sides_measured_for_issue_13() -> None:
    spans = {f: CellScheme("m", 0, f * R, R, 5.0).span for f in (2.0, 1.0, 2.0 / 3.0, 0.5)}
    assert spans == {2.0: 1, 1.0: 2, 2.0 / 3.0: 3, 0.5: 4}
    assert CellScheme("m", 0, R, R, 5.0, margin_rad=0.0).span == 1  # no margin: the bare reach


def test_a_bad_margin_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match="margin_rad"):
        CellScheme("m", 0, R, R, 5.0, margin_rad=-0.1)
    with pytest.raises(ValueError, match="margin_rad"):
        CellScheme("m", 0, R, R, 5.0, margin_rad=math.nan)
