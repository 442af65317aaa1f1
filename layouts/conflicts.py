"""The area-conflict rule: two areas of a layout conflict when their interiors intersect (docs/layout-format.md).

The reservation protocol (`minifab.protocol.conflicts.ConflictRelation`) only knows area ids and this relation;
the monitor, the planner and the launcher all take it from here, so the three agree.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING

import shapely
from shapely.geometry import Polygon

from minifab.protocol.conflicts import ConflictRelation

if TYPE_CHECKING:
    from minifab.layouts.model import Layout

__all__ = ["TOUCH_AREA", "conflict_relation", "layout_conflicts"]

#: Areas whose polygons overlap by at most this much (m²) only touch: they do not conflict (as in the layout).
TOUCH_AREA = 1e-9


def layout_conflicts(areas: dict[str, Iterable[tuple[float, float]]]) -> ConflictRelation:
    """The conflict relation of a layout's areas: two areas conflict when their interiors intersect.

    Polygons that overlap by at most `TOUCH_AREA` (m²) only touch and do not conflict.

    Parameters
    ----------
    areas : dict of str to iterable of (float, float)
        Area id → the vertices (m) of its polygon, in the order the relation lists the areas.

    Returns
    -------
    ConflictRelation
        The areas (in the order given) and every conflicting pair, each once.
    """
    shapes = {area_id: Polygon(points) for area_id, points in areas.items()}
    tree_ids = list(shapes)
    tree = shapely.STRtree([shapes[i] for i in tree_ids])
    pairs = []
    for i, area_id in enumerate(tree_ids):
        for j in tree.query(shapes[area_id]):
            if j > i and shapes[area_id].intersection(shapes[tree_ids[j]]).area > TOUCH_AREA:
                pairs.append((area_id, tree_ids[j]))
    return ConflictRelation(areas=tree_ids, pairs=pairs)


def conflict_relation(layout: Layout) -> ConflictRelation:
    """Two areas conflict when their interiors intersect (the monitor's rule, from the layout's polygons).

    Parameters
    ----------
    layout : Layout
        A loaded layout; its areas' polygons decide the conflicts (`layout_conflicts`).

    Returns
    -------
    ConflictRelation
        The layout's areas (in file order) and every conflicting pair.
    """
    return layout_conflicts({area.id: area.polygon for area in layout.areas})
