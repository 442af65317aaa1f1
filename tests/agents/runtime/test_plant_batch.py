"""The batched planar plant (`control.plant_batch`, stepped by an agent host's control thread) equals the scalar
`PlantStepper` of a lone agent step by step, bit for bit: truth, estimate, saturations, whatever the commands, the
start states, the seeds, pulses, and rows joining and leaving."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from minifab.control.motors import SkewDerating
from minifab.control.plant import PlantConfig
from minifab.control.plant_batch import BatchPlantStepper
from minifab.control.plant_sim import PlantStepper
from minifab.control.sensing import DisturbancePulses

DT = 1e-3
PLANTS = {
    "default": PlantConfig(),
    "pulses": PlantConfig(disturbance=DisturbancePulses(force=3.0, torque=0.02, count=3, window=(0.0, 0.02))),
    "linear": PlantConfig(derating=SkewDerating(law="linear")),
    "sinc": PlantConfig(derating=SkewDerating(law="sinc")),
    "unrotated": PlantConfig(rotate=False),
}

coordinate = st.floats(-1.0, 1.0, allow_nan=False)
angle = st.floats(-0.02, 0.02, allow_nan=False)
start = st.tuples(st.tuples(coordinate, coordinate, angle), st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3),
                                                                        st.floats(-0.01, 0.01)),
                  st.integers(0, 2**31))
# commands up to ±30 m/s² (x, y) and ±3 rad/s² (θ): both inside the motors' capability and saturating them
command = st.tuples(st.floats(-30, 30), st.floats(-30, 30), st.floats(-3, 3))


def same(batch: BatchPlantStepper, scalars: list[PlantStepper]) -> None:
    for row, scalar in zip(batch.rows, scalars, strict=True):
        assert row.true_x == scalar.true_x and row.true_v == scalar.true_v
        assert row.x == scalar.x and row.v == scalar.v
        assert row.saturations == scalar.saturations


@settings(max_examples=40, deadline=None)
@given(plant=st.sampled_from(sorted(PLANTS)), starts=st.lists(start, min_size=1, max_size=5),
       commands=st.lists(st.lists(command, min_size=5, max_size=5), min_size=1, max_size=25))
def test_every_row_follows_its_scalar_stepper_bit_for_bit(plant, starts, commands):
    config = PLANTS[plant]
    batch = BatchPlantStepper(config, DT)
    scalars = []
    for x0, v0, seed in starts:
        batch.add(x0, v0, seed=seed)
        scalars.append(PlantStepper(config, DT, x0, v0, seed))
    same(batch, scalars)
    for period in commands:
        u = np.asarray(period[: len(scalars)], dtype=float)
        batch.step(u)
        for scalar, row in zip(scalars, u.tolist(), strict=True):
            scalar.advance(row, DT)
        same(batch, scalars)


@settings(max_examples=20, deadline=None)
@given(starts=st.lists(start, min_size=3, max_size=5), leave=st.integers(0, 2), periods=st.integers(1, 15),
       cmd=command)
def test_rows_joining_leaving_and_stepped_alone_keep_their_streams(starts, leave, periods, cmd):
    config = PLANTS["default"]
    batch = BatchPlantStepper(config, DT)
    scalars = []
    for x0, v0, seed in starts[:-1]:
        batch.add(x0, v0, seed=seed)
        scalars.append(PlantStepper(config, DT, x0, v0, seed))
    for _ in range(periods):
        batch.step(np.asarray([cmd] * len(scalars)))
        for scalar in scalars:
            scalar.advance(cmd, DT)
    x0, v0, seed = starts[-1]  # a courier that starts later
    batch.add(x0, v0, seed=seed)
    scalars.append(PlantStepper(config, DT, x0, v0, seed))
    batch.remove(batch.rows[leave])  # a courier that stopped
    del scalars[leave]
    same(batch, scalars)
    batch.rows[0].advance(cmd, 3 * DT)  # one row alone (the others stand still)
    scalars[0].advance(cmd, 3 * DT)
    batch.step(np.asarray([cmd] * len(scalars)))
    for scalar in scalars:
        scalar.advance(cmd, DT)
    same(batch, scalars)
