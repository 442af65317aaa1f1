"""K planar-motor plants (`minifab.control.plant`) stepped together, one control period at a time, with numpy.

`BatchPlantStepper` is `minifab.control.plant_sim.PlantStepper` vectorised over the couriers of one agent host: the
same model, the same order of floating-point operations per courier and the same random streams, so every row
follows its scalar stepper bit for bit (tests/agents/runtime/test_plant_batch.py checks this with hypothesis). Per
control period and courier: the drive rotates the held command into the body frame by the last *sensed* θ; over
each substep the motors deliver it (clipped per motor to f(θ)·F_k at the true θ, §2), it is rotated back by the
true θ, any disturbance pulse is added and the true state integrated exactly; then the sensor measures the new pose
(y = Q(x + n)) and the α–β observer updates its estimate with the command.

Every row shares the plant and the control period; rows come and go (`add`, `remove`) as couriers start and stop.
The arithmetic of a period runs on (3, K) arrays; only what a scalar stream must do in order stays per row in
Python: the sensor noise (each row its own ``random.Random(seed)``, three draws a period), the rare saturated
substep (`MotorDrive` allocation) and disturbance pulses (each row its own times).
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence

import numpy as np

from minifab.control.plant import MotorDrive, PlantConfig

__all__ = ["BatchPlantStepper", "PlantRow"]


class PlantRow:
    """One courier's plant in a `BatchPlantStepper`: the interface of `PlantStepper` the agent's loop reads.

    ``x``, ``v`` are the observer's estimate, ``true_x``, ``true_v`` the simulated truth (lists of 3 floats, read
    from the batch); `advance` steps this row alone (the batch's `step` steps every row at once).

    Parameters
    ----------
    batch : BatchPlantStepper
        The batch the row lives in.
    """

    exact = False  # the estimate is not the truth (as `PlantStepper.exact`)

    def __init__(self, batch: BatchPlantStepper) -> None:
        self.batch = batch
        self.index = -1  # position in the batch's arrays (kept up to date by the batch); -1: removed

    def _column(self, array: np.ndarray) -> list[float]:
        return array[:, self.index].tolist()

    @property
    def x(self) -> list[float]:
        """The estimated pose x̂."""
        return self._column(self.batch.xh)

    @property
    def v(self) -> list[float]:
        """The estimated velocity v̂."""
        return self._column(self.batch.vh)

    @property
    def true_x(self) -> list[float]:
        """The true pose."""
        return self._column(self.batch.tx)

    @property
    def true_v(self) -> list[float]:
        """The true velocity."""
        return self._column(self.batch.tv)

    @property
    def saturations(self) -> int:
        """Substeps of this row in which some motor force was clipped to its derated limit."""
        return self.batch.saturations[self.index]

    def advance(self, u, seconds: float) -> None:
        """Hold the command u over ``round(seconds / dt)`` control periods (at least one), this row only.

        Parameters
        ----------
        u : sequence of 3 float
            The world-frame acceleration command.
        seconds : float
            How long to hold it (s).
        """
        batch = self.batch
        for _ in range(max(1, round(seconds / batch.dt))):
            batch.step_rows([self.index], np.asarray([u], dtype=float))


class BatchPlantStepper:
    """The planar-motor plants of K couriers, stepped period by period together (see the module doc).

    Parameters
    ----------
    plant : PlantConfig
        The plant every row simulates.
    dt : float
        The control period (s), > 0.

    Raises
    ------
    ValueError
        If dt is not positive.
    """

    def __init__(self, plant: PlantConfig, dt: float) -> None:
        if not dt > 0:
            raise ValueError(f"control period must be positive, got {dt!r}")
        self.config = plant
        self.dt = float(dt)
        geometry = plant.geometry
        self._drive: MotorDrive | None = None
        self._A = geometry.accel_matrix().tolist()
        self._limits = list(geometry.force_limits)
        faces = np.asarray(plant.envelope().q, dtype=float)
        self._faces = (faces[:, 0][None, :], faces[:, 1][None, :], faces[:, 2][None, :])
        self._face_matrix = faces  # (12, 3)
        self._derating = plant.derating
        self._rotate = plant.rotate
        self._sub = max(1, math.ceil(self.dt / plant.substep - 1e-9))
        self._h = self.dt / self._sub
        self._gain_a, self._gain_b = plant.observer.gains(self.dt)
        sensor = plant.sensor
        self._noise = (sensor.noise, sensor.noise, sensor.angle_noise)
        self._quantum = (sensor.quantum, sensor.quantum, sensor.angle_quantum)
        self._noise_column = np.asarray(self._noise, dtype=float)[:, None]
        self._quantum_column = np.asarray(self._quantum, dtype=float)[:, None]
        self.rows: list[PlantRow] = []
        self._rngs: list[random.Random] = []
        self.pulses: list[list[tuple[float, float, tuple[float, float, float]]]] = []
        self.periods: list[int] = []
        self.saturations: list[int] = []
        empty = np.zeros((3, 0))
        self.tx, self.tv, self.xh, self.vh, self.y = (empty.copy() for _ in range(5))

    def __len__(self) -> int:
        return len(self.rows)

    # --- rows ---------------------------------------------------------------------------------------------
    def add(self, x0, v0=(0.0, 0.0, 0.0), seed: int = 0) -> PlantRow:
        """A new row from the true state (x0, v0), as ``PlantStepper(plant, dt, x0, v0, seed)`` starts.

        Parameters
        ----------
        x0 : sequence of 3 float
            The true start pose.
        v0 : sequence of 3 float, optional
            The true start velocity (also the estimate's v̂₀).
        seed : int, optional
            The seed of the row's noise and pulse streams.

        Returns
        -------
        PlantRow
            The row.
        """
        rng = random.Random(seed)
        geometry = self.config.geometry
        pulses = [(t0, t1, tuple(float(c) for c in d))
                  for t0, t1, d in self.config.disturbance.draw(np.random.default_rng(seed), geometry)]
        tx = [float(c) for c in x0]
        tv = [float(c) for c in v0]
        y = self._measure_row(rng, tx)
        row = PlantRow(self)
        row.index = len(self.rows)
        self.rows.append(row)
        self._rngs.append(rng)
        self.pulses.append(pulses)
        self.periods.append(0)
        self.saturations.append(0)
        column = lambda a, values: np.concatenate([a, np.asarray(values, dtype=float)[:, None]], axis=1)  # noqa: E731
        self.tx, self.tv = column(self.tx, tx), column(self.tv, tv)
        self.y, self.xh, self.vh = column(self.y, y), column(self.xh, y), column(self.vh, tv)
        return row

    def remove(self, row: PlantRow) -> None:
        """Drop a row (its courier stopped); the others keep their state and streams.

        Parameters
        ----------
        row : PlantRow
            A row of this batch.
        """
        i = row.index
        if i < 0 or i >= len(self.rows) or self.rows[i] is not row:
            return
        for name in ("rows", "_rngs", "pulses", "periods", "saturations"):
            del getattr(self, name)[i]
        for name in ("tx", "tv", "xh", "vh", "y"):
            setattr(self, name, np.delete(getattr(self, name), i, axis=1))
        row.index = -1
        for j, other in enumerate(self.rows):
            other.index = j

    # --- stepping -----------------------------------------------------------------------------------------
    def _measure_row(self, rng: random.Random, x) -> list[float]:
        """y = Q(x + n) of one row, drawing from its stream exactly as `PlantStepper.measure`."""
        uniform = rng.uniform
        y = []
        for j in range(3):
            value = x[j] + uniform(-1.0, 1.0) * self._noise[j] if self._noise[j] > 0 else x[j]
            q = self._quantum[j]
            y.append(round(value / q) * q if q > 0 else value)
        return y

    def _factor(self, theta: np.ndarray) -> np.ndarray:
        """f(θ) of `SkewDerating.factor`, elementwise with the same operations."""
        law = self._derating
        r = np.abs(theta) / law.zero_angle
        if law.law == "cos":
            f = np.cos(0.5 * math.pi * r)
        elif law.law == "linear":
            f = 1.0 - r
        else:
            with np.errstate(invalid="ignore", divide="ignore"):
                f = np.where(r == 0.0, 1.0, np.sin(math.pi * r) / (math.pi * r))
        return np.where(r >= 1.0, 0.0, f)

    def _never_clipped(self, theta: np.ndarray, omega: np.ndarray, body: np.ndarray) -> bool:
        """Whether no row can need more than f(θ) in any substep of this period (else every substep is checked, as
        the scalar stepper does): the largest Υ(body command) of the rows, computed to rounding error, stays under
        f at the largest |θ| any row reaches, |θ| + |θ̇|·dt + ½·|θ̈|·dt² (no pulse acts; f is non-increasing in
        |θ|), with a margin far above both rounding errors."""
        dt = self.dt
        reach = float(np.max(np.abs(theta) + np.abs(omega) * dt + 0.5 * dt * dt * np.abs(body[2]))) + 1e-15
        return float(np.max(self._face_matrix @ body)) <= self._derating.factor(reach) * (1.0 - 1e-9)

    def step(self, u: np.ndarray) -> None:
        """One control period of every row under its command (held over the period, ZOH).

        Parameters
        ----------
        u : ndarray, shape (K, 3)
            The world-frame command of each row, in row order.
        """
        if len(self.rows):
            self.step_rows(None, u)

    def step_rows(self, rows: Sequence[int] | None, u: np.ndarray) -> None:
        """One control period of the rows ``rows`` (None: all) under their commands; the others stand still.

        Parameters
        ----------
        rows : sequence of int or None
            Row indices, or None for every row.
        u : ndarray, shape (len(rows), 3)
            The world-frame command of each stepped row.
        """
        index = list(range(len(self.rows))) if rows is None else list(rows)
        if rows is None:
            tx, tv, xh, vh = self.tx, self.tv, self.xh, self.vh
            y_prev = self.y
        else:
            tx, tv, xh, vh = (a[:, index] for a in (self.tx, self.tv, self.xh, self.vh))
            y_prev = self.y[:, index]
        ut = np.asarray(u, dtype=float).T  # (3, K)
        u0, u1, u2 = ut[0], ut[1], np.ascontiguousarray(ut[2])
        if self._rotate:  # the drive: world command → body frame by the sensed angle
            c, s = np.cos(y_prev[2]), np.sin(y_prev[2])
            b0, b1, b2 = c * u0 + s * u1, -s * u0 + c * u1, u2
        else:
            b0, b1, b2 = u0.copy(), u1.copy(), u2
        pulsed = [k for k, i in enumerate(index) if self.pulses[i]] if any(self.pulses) else []
        if not pulsed and self._never_clipped(tx[2], tv[2], np.stack([b0, b1, b2])):
            self._substeps_unclipped(tx, tv, b0, b1, b2)
        else:
            fa, fb, fc = self._faces
            need = np.max(fa * b0[:, None] + fb * b1[:, None] + fc * b2[:, None], axis=1)
            self._substeps(index, tx, tv, b0, b1, b2, need, pulsed)
        # The sensor (each row's own stream, in order) and the observer, driven by the command just held.
        if rows is None:
            self.periods = [p + 1 for p in self.periods]
        else:
            for i in index:
                self.periods[i] += 1
        y = self._measure(index, tx)
        dt = self.dt
        ga, gb = self._gain_a, self._gain_b / dt
        xp = xh + vh * dt + 0.5 * dt * dt * ut
        r = y - xp
        xh[...] = xp + ga * r
        vh[...] = vh + ut * dt + gb * r
        if rows is None:
            self.y = y
        else:
            for name, value in (("tx", tx), ("tv", tv), ("xh", xh), ("vh", vh), ("y", y)):
                getattr(self, name)[:, index] = value

    def _substeps_unclipped(self, tx: np.ndarray, tv: np.ndarray, b0: np.ndarray, b1: np.ndarray,
                            b2: np.ndarray) -> None:
        """The substeps of a period in which no motor saturates and no pulse acts, all at once: θ does not depend on
        x, y, so its substep sequence comes first, then every substep's rotation, then the x, y sequences. Each
        sequence v_{i+1} = v_i + h·a_i, x_{i+1} = x_i + (v_i·h + ½h²·a_i) is a running sum (`numpy.add.accumulate`
        adds in order), so every value is the one the substep loop of `_substeps` computes."""
        h, n = self._h, self._sub
        half = 0.5 * h * h
        x2, w2 = tx[2], tv[2]
        k = x2.shape[0]
        w_theta = np.add.accumulate(np.concatenate([w2[None], np.broadcast_to(h * b2, (n, k))]), axis=0)
        theta = np.add.accumulate(np.concatenate([x2[None], w_theta[:n] * h + half * b2]), axis=0)
        if self._rotate:
            c, s = np.cos(theta[:n]), np.sin(theta[:n])
            acc = np.stack([c * b0 - s * b1, s * b0 + c * b1], axis=1)  # (n, 2, K)
        else:
            acc = np.broadcast_to(np.stack([b0, b1])[None], (n, 2, k))
        w_xy = np.add.accumulate(np.concatenate([tv[None, :2], h * acc]), axis=0)
        x_xy = np.add.accumulate(np.concatenate([tx[None, :2], w_xy[:n] * h + half * acc]), axis=0)
        tx[:2], tv[:2] = x_xy[n], w_xy[n]
        x2[...], w2[...] = theta[n], w_theta[n]

    def _substeps(self, index: list[int], tx: np.ndarray, tv: np.ndarray, b0: np.ndarray, b1: np.ndarray,
                  b2: np.ndarray, need: np.ndarray, pulsed: list[int]) -> None:
        """The substeps of a period, each checked for saturation (`_clipped`) and pulses, as `PlantStepper`."""
        h = self._h
        half = 0.5 * h * h
        x2 = tx[2]
        acc = np.empty_like(tx)
        for sub in range(self._sub):
            a_b0, a_b1, a_b2 = b0, b1, b2
            cap = self._factor(x2)
            over = ~(need <= cap)
            if over.any():
                a_b0, a_b1, a_b2 = b0.copy(), b1.copy(), b2.copy()
                for k in np.flatnonzero(over).tolist():
                    a_b0[k], a_b1[k], a_b2[k] = self._clipped(index[k], (b0[k], b1[k], b2[k]), float(cap[k]))
            if self._rotate:
                c, s = np.cos(x2), np.sin(x2)
                np.multiply(c, a_b0, out=acc[0])
                acc[0] -= s * a_b1
                np.multiply(s, a_b0, out=acc[1])
                acc[1] += c * a_b1
            else:
                acc[0], acc[1] = a_b0, a_b1
            acc[2] = a_b2
            for k in pulsed:
                i = index[k]
                ti = self.periods[i] * self.dt + sub * h
                for t0, t1, d in self.pulses[i]:
                    if t0 <= ti < t1:
                        acc[0, k] += d[0]
                        acc[1, k] += d[1]
                        acc[2, k] += d[2]
            tx += tv * h + half * acc
            tv += h * acc

    def _measure(self, index: list[int], tx: np.ndarray) -> np.ndarray:
        """y = Q(x + n) of the rows ``index`` (true poses ``tx``), each drawing from its own stream in axis order
        exactly as `PlantStepper.measure` (``uniform(-1, 1)`` is ``-1 + 2·random()``; ``rint`` rounds half to even,
        as ``round``)."""
        noisy = [j for j in range(3) if self._noise[j] > 0]
        if len(noisy) == 3 and all(q > 0 for q in self._quantum):  # the usual sensor: one expression for all
            rngs = self._rngs
            draws = np.array([f() for i in index for f in (rngs[i].random,) * 3]).reshape(len(index), 3).T
            return np.rint((tx + (-1.0 + 2.0 * draws) * self._noise_column) / self._quantum_column) \
                * self._quantum_column
        y = tx.copy()
        if noisy:
            rngs = self._rngs
            draws = np.array([rngs[i].random() for i in index for _ in noisy]).reshape(len(index), len(noisy)).T
            draws = -1.0 + 2.0 * draws
            for row, j in enumerate(noisy):
                y[j] = tx[j] + draws[row] * self._noise[j]
        for j in range(3):
            q = self._quantum[j]
            if q > 0:
                y[j] = np.rint(y[j] / q) * q
        return y

    def _clipped(self, i: int, body, cap: float) -> tuple[float, float, float]:
        """The body acceleration row i's motors deliver: allocate, clip each motor to cap·F_k
        (`PlantStepper._clipped`)."""
        if self._drive is None:
            self._drive = MotorDrive(self.config.geometry)
        applied = []
        clipped = False
        for f, lim in zip(self._drive.forces([float(b) for b in body]).tolist(), self._limits, strict=True):
            bound = cap * lim
            if f > bound or f < -bound:
                clipped = clipped or abs(f) > bound * (1 + 1e-9) + 1e-12
                f = bound if f > 0 else -bound
            applied.append(f)
        self.saturations[i] += clipped
        A = self._A
        return tuple(row[0] * applied[0] + row[1] * applied[1] + row[2] * applied[2] + row[3] * applied[3]
                     for row in A)
