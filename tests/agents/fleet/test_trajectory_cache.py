"""The fleet simulation's `TrajectoryCache`: one motion serves every area that is a translate of another (the cells
of a grid), and its screened hand-over flags equal the exhaustive `in_domain` scan."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from minifab.agents.fleet.trajectories import TrajectoryCache, compute_trajectory, translation_class
from minifab.control.hybrid import HybridController
from minifab.layouts.generators import grid_toml
from minifab.layouts.loader import load_layout

DT = 1e-3


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    path = tmp_path_factory.mktemp("grid") / "grid-6x6.toml"
    path.write_text(grid_toml(6, 6))
    return load_layout(path)


def translates(layout):
    """Pairs of transitions whose certificates are translates (same class, different goals)."""
    by_class: dict = {}
    for t in layout.transitions:
        by_class.setdefault(translation_class(t.certificate), []).append(t)
    return [group for group in by_class.values() if len(group) > 1]


def test_interior_cells_of_a_grid_share_classes(grid):
    groups = translates(grid)
    assert groups, "a 6 × 6 grid has interior cells that are translates of each other"
    assert len({translation_class(t.certificate) for t in grid.transitions}) < len(grid.transitions) / 2


@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_a_cached_translate_is_the_directly_computed_motion(grid, data):
    group = data.draw(st.sampled_from(translates(grid)))
    first, second = data.draw(st.permutations(group))[:2]
    a, b = first.certificate, second.certificate
    # Enter from a source-area goal at rest, relative to each certificate's goal at the same offset.
    back = [t for t in grid.transitions if t.target == first.source and t.source != first.source]
    start = data.draw(st.sampled_from(back)).goal if back else a.goal
    offset = (start[0] - a.goal[0], start[1] - a.goal[1])
    assume(HybridController(a).in_domain(start, (0.0, 0.0, 0.0)))
    cache = TrajectoryCache(DT)
    cache.get(a, start, (0.0, 0.0, 0.0))
    x0 = (b.goal[0] + offset[0], b.goal[1] + offset[1], start[2])
    assume(HybridController(b).in_domain(x0, (0.0, 0.0, 0.0)))
    shared = cache.get(b, x0, (0.0, 0.0, 0.0))
    assert cache.hits == 1 and cache.misses == 1
    direct = compute_trajectory(b, x0, (0.0, 0.0, 0.0), DT)
    assert shared.steps == direct.steps
    np.testing.assert_allclose(shared.x, direct.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(shared.v, direct.v, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(shared.modes, direct.modes)
    np.testing.assert_allclose(shared.margins, direct.margins, rtol=0, atol=1e-9)
    assert cache.largest_entry_shift < 1e-9


def test_screened_flags_equal_the_exhaustive_scan(grid):
    cache = TrajectoryCache(DT)
    checked = 0
    for t in grid.transitions[:40]:
        after = [n for n in grid.transitions if n.source == t.target and n.target != t.source]
        back = [b for b in grid.transitions if b.target == t.source and b.source != t.target]
        if not after or not back:
            continue
        trajectory = cache.get(t.certificate, back[0].goal, (0.0, 0.0, 0.0))
        nxt = after[0].certificate
        lazy = cache.domain_flags(trajectory, nxt)
        first = lazy.first(1)
        flags = lazy.all()
        checker = HybridController(nxt)
        exhaustive = [checker.in_domain(tuple(x), tuple(v)) for x, v in zip(trajectory.x[:-1], trajectory.v[:-1],
                                                                            strict=True)]
        exhaustive.append(checker.in_domain(t.certificate.goal, (0.0, 0.0, 0.0)))
        np.testing.assert_array_equal(flags, np.array(exhaustive))
        hits = np.flatnonzero(flags[:-1])
        hits = hits[hits >= 1]
        assert first == (int(hits[0]) if len(hits) else None)
        late = hits[(hits >= 40) & (hits % 8 == 0)]
        assert cache.domain_flags(trajectory, nxt).first(40, 8) == (int(late[0]) if len(late) else None)
        checked += int(flags.any())
    assert checked > 5  # hand-overs were possible on most of these legs


def test_a_full_cache_evicts_the_least_recently_used_legs_and_stays_exact(grid):
    legs = [(t.certificate, b.goal) for t in grid.transitions[:12]
            for b in grid.transitions if b.target == t.source and b.source != t.target][:12]
    small = TrajectoryCache(DT, max_steps=3_000)
    for certificate, start in legs + legs:
        got = small.get(certificate, start, (0.0, 0.0, 0.0))
        direct = compute_trajectory(certificate, start, (0.0, 0.0, 0.0), DT)
        np.testing.assert_allclose(got.x, direct.x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(got.margins, direct.margins, rtol=0, atol=1e-9)
    assert small.evictions > 0
    assert small.stats()["cached_steps"] <= 3_000 or small.legs == 1
