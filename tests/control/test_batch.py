"""The batched hybrid law matches `HybridController` step by step; the batched simulator and `minifab certify`."""

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import MultiPoint

from minifab.agents.cli import main
from minifab.control.batch import JOIN, MODE_NAMES, NONE, STOP, BatchController
from minifab.control.batch_sim import batch_throughput, sample_savable_starts, simulate_batch
from minifab.control.certify import certify
from minifab.control.domain import ConvexDomain
from minifab.control.errors import ControlError, StartError
from minifab.control.hybrid import HybridController
from minifab.control.params import ControllerParams

BOX = ConvexDomain.from_polygon([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]], (-0.02, 0.02))
BOX_CERT = certify(BOX, (0.0, 0.0, 0.0))


def random_area(seed):
    rng = np.random.default_rng(seed)
    angles = np.sort(rng.uniform(0, 2 * math.pi, rng.integers(3, 8)))
    radii = rng.uniform(0.07, 0.2, len(angles))
    hull = MultiPoint(np.column_stack([radii * np.cos(angles), radii * np.sin(angles)])).convex_hull
    half = float(rng.uniform(0.01, 0.03))
    area = ConvexDomain.from_polygon(list(hull.exterior.coords)[:-1], (-half, half))
    centre = area.shapely_polygon().representative_point()
    return area, (centre.x, centre.y, float(rng.uniform(-0.3, 0.3)) * half)


def lockstep(certs, x, v, steps, dt=1e-4):
    """Step the batch and one HybridController per courier together (each from the batch's state); worst |Δu|."""
    batch = BatchController(certs, len(x)) if not isinstance(certs, list) else BatchController(certs)
    singles = [HybridController(certs if not isinstance(certs, list) else certs[m]) for m in range(len(x))]
    X, Vv = np.array(x, dtype=float), np.array(v, dtype=float)
    worst, modes_seen = 0.0, set()
    for _ in range(steps):
        out = batch.step(X, Vv)
        ref = [h.step(list(X[m]), list(Vv[m])) for m, h in enumerate(singles)]
        U = np.array([r.u for r in ref])
        worst = max(worst, float(np.max(np.abs(U - out.u))))
        assert [MODE_NAMES[int(c)] for c in out.mode] == [r.mode for r in ref]
        for name in ("sigma", "sigma_a", "sigma_b", "sigma_s", "zeta", "upsilon"):
            a = getattr(out, name)
            b = np.array([getattr(r, name) for r in ref])
            assert np.allclose(a, b, rtol=1e-9, atol=1e-9) or np.array_equal(np.isinf(a), np.isinf(b)), name
        modes_seen |= {r.mode for r in ref}
        X = X + Vv * dt + 0.5 * dt * dt * out.u
        Vv = Vv + dt * out.u
    return worst, modes_seen


@settings(max_examples=8)
@given(st.integers(0, 2**31))
def test_batch_matches_hybrid_controller_step_by_step_on_random_areas_and_states(seed):
    try:
        area, goal = random_area(seed)
        cert = certify(area, goal)
    except ControlError:
        return
    x, v, _ = sample_savable_starts(BatchController(cert, 1), 30, np.random.default_rng(seed))
    worst, modes = lockstep(cert, x, v, 300)
    assert worst <= 1e-9
    assert "j" in modes


def test_batch_matches_through_stop_join_and_velocity_modes():
    """The issue's example (Σδ ≈ 1.5, savable) runs s first; mixed with a join start (Σδ ≤ HANDOVER_DELTA, moving
    away from the goal), a start pressing a face (Φ_S at activation too) and one at rest, over a whole run."""
    x = [[0.091, 0.091, 0.0], [-0.02, 0.03, 0.0], [-0.08, 0.05, -0.015], [0.0, 0.0, 0.0]]
    v = [[0.7, 0.7, 0.0], [-0.2, 0.05, 0.0], [-0.5, 0.1, -0.2], [0.0, 0.0, 0.0]]
    codes = BatchController(BOX_CERT, 4).classify(x, v)
    assert codes[0] == STOP and codes[1] == JOIN
    worst, modes = lockstep(BOX_CERT, x, v, 3000)
    assert worst <= 1e-9
    assert {"s", "j", "vw", "v"} <= modes


def test_per_courier_certificates():
    other = certify(ConvexDomain.from_polygon([[-0.12, -0.08], [0.1, -0.1], [0.14, 0.06], [-0.02, 0.12]],
                                              (-0.015, 0.015)), (0.01, 0.0, 0.0))
    certs = [BOX_CERT, other, BOX_CERT, other]
    x = [[0.05, 0.06, 0.01], [0.0, 0.0, 0.01], [-0.05, 0.02, 0.0], [0.03, -0.02, -0.01]]
    v = [[0.3, 0.5, -0.1], [0.2, -0.3, 0.1], [0.0, 0.0, 0.0], [-0.4, 0.1, 0.05]]
    worst, _ = lockstep(certs, x, v, 1500)
    assert worst <= 1e-9


def test_per_courier_certificates_mixing_the_paper_and_the_direct_field():
    direct = certify(BOX, (0.02, -0.01, 0.0), ControllerParams(field="fast"))
    assert direct.design == "direct" and not direct.field.separable
    certs = [BOX_CERT, direct, direct, BOX_CERT]
    x = [[0.05, 0.06, 0.01], [0.09, -0.08, 0.01], [-0.05, 0.02, 0.0], [0.03, -0.02, -0.01]]
    v = [[0.3, 0.5, -0.1], [0.2, -0.3, 0.1], [0.6, 0.0, 0.0], [-0.4, 0.1, 0.05]]
    worst, modes = lockstep(certs, x, v, 1500)
    assert worst <= 1e-9 and "v" in modes
    shared, _ = lockstep(direct, x[1:3], v[1:3], 1500)  # one shared direct certificate
    assert shared <= 1e-9


def test_classify_matches_and_unsavable_starts_are_refused():
    rng = np.random.default_rng(3)
    x = rng.uniform([-0.1, -0.1, -0.02], [0.1, 0.1, 0.02], (300, 3))
    d = rng.normal(size=(300, 3))
    v = d / np.sqrt(np.sum([1, 1, 4] * d * d, axis=1))[:, None] * rng.uniform(0.3, 1.0, (300, 1))
    batch = BatchController(BOX_CERT, 300)
    codes = batch.classify(x, v)
    h = HybridController(BOX_CERT)
    assert [MODE_NAMES.get(int(c)) for c in codes] == [h.classify(list(a), list(b)) for a, b in zip(x, v, strict=True)]
    bad = int(np.flatnonzero(codes == NONE)[0])
    with pytest.raises(StartError, match=f"courier {bad}"):
        batch.step(x, v)


def test_batched_monte_carlo_has_no_violations_and_settles():
    batch = BatchController(BOX_CERT, 300)
    x, v, _ = sample_savable_starts(batch, 300, np.random.default_rng(7))
    result = simulate_batch(batch, x, v, 1.0, 1e-4)
    assert result.violations() == {"upsilon (2)": 0, "velocity (3)": 0, "position (5)": 0, "backwards switch": 0}
    assert not np.any(np.isnan(result.settled_at))
    assert np.all(result.settled_at < 0.8)
    # the same runs through the scalar simulator settle at the same times
    from minifab.control.simulate import simulate

    for m in (0, 1, 2):
        tr = simulate(HybridController(BOX_CERT), x[m], v[m], 1.0, 1e-4)
        assert tr.settled_at(BOX_CERT.goal) == pytest.approx(result.settled_at[m])


def test_throughput_figure_is_reported():
    figures = batch_throughput(BOX_CERT, couriers=50, steps=20, repeat=1)
    assert figures["courier_steps_per_second"] > 0 and figures["couriers"] == 50


def test_fast_field_if_available():
    try:
        cert = certify(BOX, (0.0, 0.0, 0.0), ControllerParams(field="fast"))
    except ControlError:
        pytest.skip("the fast field is not available")
    x, v, _ = sample_savable_starts(BatchController(cert, 1), 20, np.random.default_rng(1))
    worst, _ = lockstep(cert, x, v, 600)
    assert worst <= 1e-9 and cert.design == "direct"  # the fast family's non-separable field, batched


SCENARIO = """
[region]
polygon = [[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]]
theta = [-0.02, 0.02]
goal = [0.0, 0.0, 0.0]
[start]
x = [0.05, 0.06, 0.01]
[run]
duration = 1.0
control_period = 0.0002
"""


def test_certify_command(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO)
    out = tmp_path / "c.json"
    assert main(["certify", str(path), "--samples", "60", "--seed", "2", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "V* =" in text and "footnote 1" in text and "violations" in text and "settle time" in text
    report = json.loads(out.read_text())
    assert report["monte_carlo"]["total_violations"] == 0
    assert report["monte_carlo"]["samples"] == 60
    assert report["monte_carlo"]["settle_time"]["settled"] == 60
    assert {c["name"] for c in report["certificate"]["checks"]} >= {"footnote 1: sup Υ(Dv̂ v̂) on 𝒱"}
    assert all("point" in c for c in report["certificate"]["checks"])


def test_certify_command_with_a_plant(tmp_path, capsys):
    path = tmp_path / "p.toml"
    path.write_text(SCENARIO + "\n[plant]\ndisturbance_force = 2.0\npulse_count = 2\n")
    assert main(["certify", str(path), "--samples", "30", "--json", str(tmp_path / "p.json")]) == 0
    report = json.loads((tmp_path / "p.json").read_text())
    assert report["plant"]["margin"]["translation"] > 0
    assert report["monte_carlo"]["total_violations"] == 0


def test_certify_refusals_exit_2(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(SCENARIO.replace("theta = [-0.02, 0.02]", "theta = [0.02, -0.02]"))
    assert main(["certify", str(path)]) == 2
    assert "bad.toml" in capsys.readouterr().err
    path.write_text(SCENARIO + "\n[plant]\nmass = -1\n")
    assert main(["certify", str(path)]) == 2
    assert "[plant].mass" in capsys.readouterr().err
    assert main(["certify", str(tmp_path / "s.toml"), "--samples", "0"]) == 2
