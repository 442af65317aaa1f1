"""`PlantStepper`, the planar-motor plant stepped period by period for the agent's real-time loop: it must be the
same model as `run_plant` (the batch closed loop the plant property tests validate), deterministic per seed, keep
the observer within its bounds, and clip like the motors when a command exceeds the derated capability."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from minifab.control.domain import ConvexDomain
from minifab.control.params import DEFAULT_PARAMS
from minifab.control.plant import MotorDrive, PlantConfig
from minifab.control.plant_sim import PlantStepper, plant_controller, run_plant
from minifab.control.robustness import certify_for_plant
from minifab.control.sensing import DisturbancePulses, SensorModel

DT = 1e-3
BOX = ConvexDomain.from_polygon([(-0.1, -0.1), (0.1, -0.1), (0.1, 0.1), (-0.1, 0.1)], (-0.02, 0.02))
GOAL = (0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def quiet_certificate():
    return certify_for_plant(BOX, GOAL, DEFAULT_PARAMS, PlantConfig(), DT)


def step_closed_loop(controller, stepper: PlantStepper, steps: int):
    """The agent loop's order: the controller sees the estimate, the stepper holds its command for one period."""
    truth, estimates, velocities = [], [], []
    for _ in range(steps):
        truth.append(list(stepper.true_x))
        estimates.append(list(stepper.x))
        velocities.append(list(stepper.v))
        stepper.advance(controller.step(stepper.x, stepper.v).u, DT)
    return np.asarray(truth), np.asarray(estimates), np.asarray(velocities)


@pytest.mark.parametrize("pulses", [0, 3])
def test_stepper_reproduces_run_plant_on_a_noiseless_plant(quiet_certificate, pulses):
    """No sensor noise or quantisation (the only random draws that differ): with rotation, skew derating, 10
    substeps per period and the same disturbance pulses, the stepper and `run_plant` give the same trajectory."""
    plant = PlantConfig(sensor=SensorModel(0.0, 0.0, 0.0, 0.0),
                        disturbance=DisturbancePulses(force=2.0, torque=0.02, count=pulses))
    x0, v0 = (0.06, -0.05, 0.01), (-0.2, 0.3, 0.05)
    steps = 600
    reference = run_plant(plant_controller(quiet_certificate), plant, x0, v0, steps * DT, DT, seed=7)
    stepper = PlantStepper(plant, DT, x0, v0, seed=7)
    assert [p[:2] for p in stepper.pulses] == [p[:2] for p in reference.pulses]
    truth, estimates, velocities = step_closed_loop(plant_controller(quiet_certificate), stepper, steps)
    assert np.max(np.abs(truth - reference.trace.x)) < 1e-12
    assert np.max(np.abs(estimates - reference.estimates)) < 1e-12
    assert np.max(np.abs(velocities - reference.velocity_estimates)) < 1e-10
    assert stepper.saturations == reference.saturations == 0


def test_stepper_is_deterministic_per_seed_and_holds_over_missed_periods():
    plant = PlantConfig()
    u = (0.5, -0.25, 0.1)
    a, b, c = (PlantStepper(plant, DT, (0.0, 0.0, 0.0), seed=s) for s in (3, 3, 4))
    a.advance(u, 5 * DT)  # a 5-period hold (missed ticks) is 5 single periods
    for _ in range(5):
        b.advance(u, DT)
    c.advance(u, 5 * DT)
    assert a.true_x == b.true_x and a.x == b.x and a.v == b.v and a.periods == b.periods == 5
    assert a.x != c.x  # another noise stream
    # ... which reaches the truth only through the commutation angle (the drive rotates u by the sensed θ)
    assert a.true_x == pytest.approx(c.true_x, abs=1e-9) and a.true_x != c.true_x


def test_noisy_estimate_stays_within_the_observer_bounds_and_the_area(quiet_certificate):
    plant = PlantConfig()
    bound_x, bound_v = plant.observer.error_bounds(DT, plant.sensor.error_bound(),
                                                  plant.unmodelled_accel(DT, DEFAULT_PARAMS.velocity_norm))
    rng = np.random.default_rng(11)
    for seed in range(4):
        x0 = (*rng.uniform(-0.06, 0.06, 2), rng.uniform(-0.01, 0.01))
        v0 = (*rng.uniform(-0.3, 0.3, 2), 0.0)
        stepper = PlantStepper(plant, DT, x0, v0, seed=seed)
        controller = plant_controller(quiet_certificate)
        truth, estimates, velocities = [], [], []
        for _ in range(800):
            estimates.append(list(stepper.x))
            velocities.append(list(stepper.v))
            stepper.advance(controller.step(stepper.x, stepper.v).u, DT)
            truth.append(list(stepper.true_x))
        assert stepper.saturations == 0
        assert BOX.beta(np.asarray(truth)).min() >= 0.0  # the true state never leaves 𝒫
        final = np.asarray(stepper.true_x)
        assert np.all(np.abs(final - GOAL) <= (1e-5, 1e-5, 1e-4))
        assert np.all(np.abs(np.asarray(stepper.x) - final) <= bound_x)
        assert np.all(np.abs(np.asarray(stepper.v) - stepper.true_v) <= bound_v)


def test_commands_beyond_the_derated_capability_are_clipped_per_motor():
    plant = dataclasses.replace(PlantConfig(sensor=SensorModel(0.0, 0.0, 0.0, 0.0)), rotate=False, substep=DT)
    theta = 0.02
    stepper = PlantStepper(plant, DT, (0.0, 0.0, theta))
    u = (60.0, 0.0, 0.0)  # beyond the 37 m/s² axis capability, and derated at θ = 0.02
    stepper.advance(u, DT)
    assert stepper.saturations == 1
    cap = plant.derating.factor(theta)
    forces = np.clip(MotorDrive(plant.geometry).forces(u), -cap * 25.0, cap * 25.0)
    accel = plant.geometry.accel_matrix() @ forces
    assert stepper.true_v == pytest.approx(list(accel * DT), abs=1e-12)
    feasible = PlantStepper(plant, DT, (0.0, 0.0, theta))
    feasible.advance((0.5 * cap / plant.envelope().upsilon((1.0, 0.0, 0.0)), 0.0, 0.0), DT)
    assert feasible.saturations == 0
