"""The plant in the loop: sensing, observer bounds, the ideal-plant limit, and the closed-loop guarantees under the
documented noise and disturbance bounds (docs/plant.md)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from minifab.control.certify import certify
from minifab.control.domain import ConvexDomain
from minifab.control.errors import ControlError
from minifab.control.hybrid import HybridController
from minifab.control.params import ControllerParams
from minifab.control.plant import PlantConfig, derated_envelope
from minifab.control.plant_sim import plant_controller, run_plant, settle_time, simulate_plant
from minifab.control.robustness import certify_for_plant
from minifab.control.sensing import DisturbancePulses, Observer, SensorModel
from minifab.control.simulate import Trace, simulate

BOX = ConvexDomain.from_polygon([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]], (-0.02, 0.02))
GOAL = (0.0, 0.0, 0.0)
#: The documented disturbance bound of the property tests: 3 pulses of 5 ms, ‖F‖ ≤ 2 N (1.5 m/s², ~4 % of the
#: axis capability), |τ| ≤ 0.02 N·m.
PULSES = DisturbancePulses(force=2.0, torque=0.02, duration=0.005, count=3, window=(0.0, 0.2))
NOISY = PlantConfig(disturbance=PULSES)


def test_sensor_quantises_and_bounds_its_error():
    sensor = SensorModel()
    rng = np.random.default_rng(0)
    bound = sensor.error_bound()
    for _ in range(500):
        x = rng.uniform(-0.1, 0.1, 3) * [1, 1, 0.2]
        y = sensor.measure(x, rng)
        assert np.all(np.abs(y - x) <= bound + 1e-18)
        assert y[0] / 2e-7 == pytest.approx(round(y[0] / 2e-7), abs=1e-6)
        assert y[2] / 2e-6 == pytest.approx(round(y[2] / 2e-6), abs=1e-6)


@pytest.mark.parametrize("dt", [1e-4, 1e-3])
def test_observer_error_stays_within_its_l1_bound(dt):
    """Drive the α–β error dynamics with worst-case-like (sign-switching, saturated) noise and acceleration errors."""
    obs = Observer()
    a, b = obs.gains(dt)
    meas, acc = 3e-7, 1.5
    pos_bound, vel_bound = obs.error_bounds(dt, np.full(3, meas), np.full(3, acc))
    rng = np.random.default_rng(1)
    worst_e = worst_v = 0.0
    for trial in range(20):
        e, ev = rng.uniform(-meas, meas), 0.0
        period = 1 + trial * 7
        for k in range(4000):
            n = meas * (1 if (k // period) % 2 else -1) * rng.choice([1.0, 0.8])
            d = acc * (1 if (k // (period * 3)) % 2 else -1)
            e_pred = e + ev * dt - 0.5 * d * dt * dt
            ev_pred = ev - d * dt
            r = n - e_pred
            e, ev = e_pred + a * r, ev_pred + b / dt * r
            worst_e, worst_v = max(worst_e, abs(e)), max(worst_v, abs(ev))
    assert worst_e <= pos_bound[0] and worst_v <= vel_bound[0]
    assert worst_e > 0.2 * pos_bound[0]  # the bound is not vacuous


def test_ideal_plant_limit_reproduces_the_ideal_simulation():
    """No noise, no quantisation, no disturbance, one substep per period: the plant loop is ẍ = u (allocation and
    rotation by θ and back are exact up to round-off). With substeps the body-fixed force turns with θ inside a
    period, a real effect the observer bound covers."""
    plant = PlantConfig(sensor=SensorModel(0.0, 0.0, 0.0, 0.0), substep=1e-4)
    env, _, _ = derated_envelope(plant, BOX.theta)
    cert = certify(BOX, GOAL, ControllerParams(envelope=env))
    x0, v0 = (0.05, 0.06, 0.01), (0.3, 0.5, -0.1)
    ideal = simulate(HybridController(cert), x0, v0, 0.3, 1e-4)
    real = simulate_plant(HybridController(cert), plant, x0, v0, 0.3, 1e-4, seed=0)
    assert isinstance(real, Trace)
    assert real.modes == ideal.modes
    assert np.max(np.abs(real.x - ideal.x)) < 1e-12
    assert np.max(np.abs(real.u - ideal.u)) < 1e-9


def test_plant_certificate_shrinks_the_area_by_the_documented_margin():
    pc = certify_for_plant(BOX, GOAL, ControllerParams(), NOISY, 1e-3)
    m = pc.margin
    assert m.translation == pytest.approx(sum(t[0] for t in m.terms.values()))
    assert m.angle == pytest.approx(sum(t[1] for t in m.terms.values()))
    inner = pc.certificate.domain
    assert inner.theta == pytest.approx((-0.02 + m.angle, 0.02 - m.angle))
    assert np.allclose(np.sort(inner.offsets[:4]), np.sort(BOX.offsets[:4] + m.translation))
    assert pc.derating == pytest.approx(math.cos(math.pi / 2 * 0.02 / math.radians(1.8)))
    assert pc.certificate.params.envelope.q == pytest.approx(NOISY.envelope().q * pc.rotation / pc.derating)


def _start(domain, pc, seed):
    """A random start the plant controller may take over: x uniform in 𝒫, ẋ uniform in ‖ẋ‖_V < 0.95, kept if in
    the join or velocity domain with the floor's clearance and Σδ ≤ 0.95; half of the draws are pushed toward the
    boundary (x moved out along ẋ until Σδ ≈ 0.9), the cases that test (5)."""
    rng = np.random.default_rng(seed)
    lo, hi = domain.theta
    minx, miny, maxx, maxy = domain.shapely_polygon().bounds
    h = HybridController(pc.certificate)
    for _ in range(2000):
        x = rng.uniform([minx, miny, lo], [maxx, maxy, hi])
        d = rng.normal(size=3)
        v = d / math.sqrt(d[0] ** 2 + d[1] ** 2 + 4 * d[2] ** 2) * 0.95 * rng.uniform() ** (1 / 3)
        if rng.uniform() < 0.5:
            for _ in range(40):
                ahead = x + 0.002 * v / max(np.linalg.norm(v), 1e-9)
                if not pc.start_ok(ahead) or h.delta_sum(ahead, v) > 0.9:
                    break
                x = ahead
        x, v = tuple(map(float, x)), tuple(map(float, v))
        if pc.start_ok(x) and h.classify(x, v) in ("j", "vw", "v") and h.delta_sum(x, v) <= 0.95:
            return x, v
    raise AssertionError("no start found")


def _check_run(domain, pc, plant, x, v, dt, seed, duration=0.9):
    run = run_plant(plant_controller(pc), plant, x, v, duration, dt, seed)
    tr = run.trace
    assert np.min(tr.boundary_margins(domain)) >= 0.0, "left the real area 𝒫"
    assert run.saturations == 0, "asked the motors for more than the derated capability"
    assert np.max(tr.upsilon) <= 1.0 + 1e-9
    pos_err, vel_err = run.max_estimation_error()
    assert np.all(pos_err <= np.asarray(pc.margin.position_error) + 1e-15)
    assert np.all(vel_err <= np.asarray(pc.margin.velocity_error) + 1e-15)
    assert settle_time(tr, pc.certificate.goal, after=run.last_pulse_end) is not None, "did not settle"
    return run


PLANT_CERTS = {dt: certify_for_plant(BOX, GOAL, ControllerParams(), NOISY, dt) for dt in (1e-3, 1e-4)}


@settings(max_examples=40)
@given(st.integers(0, 2**31), st.integers(0, 2**31))
def test_1khz_noisy_disturbed_courier_stays_in_area_and_settles(start_seed, seed):
    pc = PLANT_CERTS[1e-3]
    x, v = _start(BOX, pc, start_seed)
    _check_run(BOX, pc, NOISY, x, v, 1e-3, seed)


@settings(max_examples=8)
@given(st.integers(0, 2**31), st.integers(0, 2**31))
def test_10khz_noisy_disturbed_courier_stays_in_area_and_settles(start_seed, seed):
    pc = PLANT_CERTS[1e-4]
    x, v = _start(BOX, pc, start_seed)
    _check_run(BOX, pc, NOISY, x, v, 1e-4, seed, duration=0.7)


@settings(max_examples=6)
@given(st.integers(0, 2**31), st.sampled_from([1e-3, 1e-4]))
def test_random_convex_areas_with_the_plant(seed, dt):
    from shapely.geometry import MultiPoint

    rng = np.random.default_rng(seed)
    angles = np.sort(rng.uniform(0, 2 * math.pi, rng.integers(4, 8)))
    radii = rng.uniform(0.08, 0.2, len(angles))
    hull = MultiPoint(np.column_stack([radii * np.cos(angles), radii * np.sin(angles)])).convex_hull
    half = float(rng.uniform(0.01, 0.025))
    try:
        area = ConvexDomain.from_polygon(list(hull.exterior.coords)[:-1], (-half, half))
        centre = area.shapely_polygon().representative_point()
        goal = (centre.x, centre.y, 0.0)
        pc = certify_for_plant(area, goal, ControllerParams(), NOISY, dt)
    except ControlError:
        return  # degenerate draw or an area the certifier refuses (its own tests cover refusals)
    x, v = _start(area, pc, seed + 1)
    _check_run(area, pc, NOISY, x, v, dt, seed, duration=0.9 if dt == 1e-3 else 0.6)


@pytest.mark.parametrize("law", ["linear", "sinc"])
def test_other_derating_laws_and_an_irregular_area(law):
    from minifab.control.motors import SkewDerating

    plant = PlantConfig(derating=SkewDerating(law), disturbance=PULSES)
    area = ConvexDomain.from_polygon([[-0.12, -0.08], [0.1, -0.1], [0.14, 0.06], [-0.02, 0.12]], (-0.015, 0.015))
    pc = certify_for_plant(area, (0.01, 0.0, 0.0), ControllerParams(), plant, 1e-3)
    h = HybridController(pc.certificate)
    x, v = (0.09, -0.06, 0.01), (0.4, -0.3, 0.2)
    assert h.classify(x, v) is not None and pc.start_ok(x)
    _check_run(area, pc, plant, x, v, 1e-3, seed=3)


def test_quiet_plant_settles_to_the_sensor_limited_tolerance():
    """Without pulses the courier settles to |e| ≤ 1e-5 m; 200 nm quantisation even allows 2e-6 m."""
    plant = PlantConfig()
    pc = certify_for_plant(BOX, GOAL, ControllerParams(), plant, 1e-4)
    run = run_plant(plant_controller(pc), plant, (0.05, 0.06, 0.01), (0.3, 0.5, -0.1), 0.8, 1e-4, seed=5)
    t = settle_time(run.trace, GOAL)
    assert t is not None and t < 0.7
    assert settle_time(run.trace, GOAL, position=2e-6, angle=2e-5, speed=2e-4) is not None
