"""Batched simulation of `minifab.control.batch.BatchController`: ẍ = u (eq. 1) integrated with an exact
zero-order hold for M couriers at once, keeping per-courier statistics (no per-step trace), for Monte Carlo
certification and throughput.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from minifab.control.batch import NONE, RANK, BatchController
from minifab.control.certify import Certificate
from minifab.control.errors import StartError
from minifab.control.simulate import SETTLE_ANGLE, SETTLE_POSITION, SETTLE_SPEED

__all__ = ["BatchResult", "batch_throughput", "sample_savable_starts", "simulate_batch"]


# --- batched simulation ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BatchResult:
    """Per-courier statistics of a batched run (violations are judged with `tolerance`).

    Parameters
    ----------
    settled_at : ndarray, shape (M,)
        The first settled time (as `Trace.settled_at`), NaN if never.
    max_upsilon : ndarray, shape (M,)
        max Υ(u) over the run.
    max_velocity_norm : ndarray, shape (M,)
        max ‖ẋ‖_V over the run.
    min_margin : ndarray, shape (M,)
        min over time and faces of β_i (the certificate's area).
    backwards : ndarray of int, shape (M,)
        The number of backwards mode switches.
    saturations : ndarray of int, shape (M,)
        The number of steps in which the saturation guard fired.
    first_mode : ndarray of int, shape (M,)
        The mode code at activation.
    final_x : ndarray, shape (M, 3)
        The final states.
    final_v : ndarray, shape (M, 3)
        The final velocities.
    steps : int
        The number of steps run.
    dt : float
        The control period (s).
    seconds : float
        The wall time of the run (s).
    """

    settled_at: np.ndarray  # (M,) first settled time (as `Trace.settled_at`), NaN if never
    max_upsilon: np.ndarray
    max_velocity_norm: np.ndarray
    min_margin: np.ndarray  # min over time and faces of β_i (the certificate's area)
    backwards: np.ndarray  # number of backwards mode switches
    saturations: np.ndarray
    first_mode: np.ndarray
    final_x: np.ndarray
    final_v: np.ndarray
    steps: int
    dt: float
    seconds: float  # wall time

    def violations(self, tolerance: float = 1e-9) -> dict[str, int]:
        """Couriers breaking (2), (3), (5) or monotone sequencing, by rule.

        Parameters
        ----------
        tolerance : float, optional
            The slack allowed on each bound.

        Returns
        -------
        dict of str to int
            The number of couriers breaking each rule.
        """
        return {
            "upsilon (2)": int(np.sum(self.max_upsilon > 1.0 + tolerance)),
            "velocity (3)": int(np.sum(self.max_velocity_norm > 1.0 + tolerance)),
            "position (5)": int(np.sum(self.min_margin < -tolerance)),
            "backwards switch": int(np.sum(self.backwards > 0)),
        }

    @property
    def courier_steps_per_second(self) -> float:
        """Throughput of the run: M · steps / wall seconds."""
        return len(self.settled_at) * self.steps / self.seconds if self.seconds > 0 else math.inf


def simulate_batch(controller: BatchController, x0, v0, duration: float, dt: float, *,
                   until_settled: bool = True) -> BatchResult:
    """Run all couriers under ẍ = u (exact ZOH) for `duration` (or until all have settled, if `until_settled`).

    Parameters
    ----------
    controller : BatchController
        The couriers' controller.
    x0 : array_like, shape (M, 3)
        The start states.
    v0 : array_like, shape (M, 3)
        The start velocities.
    duration : float
        The longest simulated time (s).
    dt : float
        The control period (s).
    until_settled : bool, optional
        Whether the run ends once every courier has settled.

    Returns
    -------
    BatchResult
        The per-courier statistics.

    Raises
    ------
    ValueError
        If x0 or v0 is not (M, 3).
    """
    import time

    M = controller.count
    x = np.array(x0, dtype=float).reshape(-1, 3)
    v = np.array(v0, dtype=float).reshape(-1, 3)
    if x.shape != (M, 3) or v.shape != (M, 3):
        raise ValueError(f"x0 and v0 must be ({M}, 3) arrays")
    x, v = np.ascontiguousarray(x.T), np.ascontiguousarray(v.T)
    steps = round(duration / dt)
    goal = controller.goal_t
    tol = np.array([SETTLE_POSITION, SETTLE_POSITION, SETTLE_ANGLE])[:, None]
    speed2 = SETTLE_SPEED * SETTLE_SPEED
    settled = np.full(M, np.nan)
    unsettled = np.ones(M, dtype=bool)
    max_ups = np.zeros(M)
    max_vn = np.zeros(M)
    min_margin = np.full(M, np.inf)
    backwards = np.zeros(M, dtype=np.int64)
    first_mode = None
    rank = None
    half = 0.5 * dt * dt
    start = time.perf_counter()
    done = 0

    def check(t: float) -> None:
        e = np.abs(x - goal) <= tol
        ok = e[0] & e[1] & e[2] & ((v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) <= speed2) & unsettled
        if ok.any():
            settled[ok] = t
            unsettled[ok] = False

    for i in range(steps):
        out = controller.step_t(x, v)
        if first_mode is None:
            first_mode = out.mode.copy()
            rank = RANK[out.mode]
        else:
            new_rank = RANK[out.mode]
            backwards += new_rank < rank
            rank = new_rank
        np.maximum(max_ups, out.upsilon, out=max_ups)
        np.maximum(max_vn, controller.last_vnorm2, out=max_vn)
        np.minimum(min_margin, controller.last_margin, out=min_margin)
        check(i * dt)
        u = out.u
        x += v * dt + half * u
        v += dt * u
        done = i + 1
        if until_settled and not unsettled.any():
            break
    np.minimum(min_margin, np.min(controller.betas_t(x), axis=0), out=min_margin)
    max_vn = np.sqrt(np.maximum(max_vn, controller._vnorm2(v)))
    check(done * dt)
    seconds = time.perf_counter() - start
    return BatchResult(settled, max_ups, max_vn, min_margin, backwards, controller.saturations.copy(),
                       first_mode if first_mode is not None else np.full(M, NONE), x.T.copy(), v.T.copy(), done,
                       dt, seconds)


def sample_savable_starts(controller: BatchController, count: int, rng: np.random.Generator,
                          *, max_rounds: int = 200) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`count` random starts in the hybrid controller's domain (x uniform in 𝒫, ẋ uniform in ‖ẋ‖_V < 1), using the
    first courier's certificate; returns (x, v, mode code).

    Parameters
    ----------
    controller : BatchController
        The controller whose first certificate is sampled.
    count : int
        The number of starts wanted.
    rng : numpy.random.Generator
        The random stream.
    max_rounds : int, optional
        The most rounds of rejection sampling.

    Returns
    -------
    x : ndarray, shape (count, 3)
        The start states.
    v : ndarray, shape (count, 3)
        The start velocities.
    mode : ndarray of int8, shape (count,)
        The mode code of each start (`BatchController.classify`).

    Raises
    ------
    StartError
        If fewer than `count` savable starts were found.
    """
    cert = controller.certificates[0]
    poly = np.asarray(cert.domain.polygon)
    lo = np.array([poly[:, 0].min(), poly[:, 1].min(), cert.domain.theta[0]])
    hi = np.array([poly[:, 0].max(), poly[:, 1].max(), cert.domain.theta[1]])
    Vs = np.sqrt(np.asarray(cert.params.velocity_norm))
    xs, vs, codes = [], [], []
    have = 0
    for _ in range(max_rounds):
        n = max(4 * (count - have), 64)
        x = rng.uniform(lo, hi, (n, 3))
        x = x[np.all(cert.domain.beta(x) >= 0.0, axis=1)]
        g = rng.normal(size=(len(x), 3))
        g /= np.linalg.norm(g, axis=1, keepdims=True)
        v = g * rng.uniform(0.0, 1.0, (len(x), 1)) ** (1.0 / 3.0) / Vs
        if not len(x):
            continue
        batch = BatchController(cert, len(x))
        code = batch.classify(x, v)
        keep = code != NONE
        xs.append(x[keep])
        vs.append(v[keep])
        codes.append(code[keep])
        have += int(keep.sum())
        if have >= count:
            break
    x, v, c = np.concatenate(xs)[:count], np.concatenate(vs)[:count], np.concatenate(codes)[:count]
    if len(x) < count:
        raise StartError(f"found only {len(x)} savable starts of {count} requested")
    return x, v, c


def batch_throughput(certificate: Certificate, couriers: int = 1000, steps: int = 2000, repeat: int = 3,
                     seed: int = 0, dt: float = 1e-4) -> dict:
    """Courier-steps per second of `simulate_batch` (controller + ZOH + statistics) from random savable starts,
    median over `repeat` runs of `steps` steps each; wall-clock and process-CPU rates.

    Parameters
    ----------
    certificate : Certificate
        The certificate shared by all couriers.
    couriers : int, optional
        The number of couriers M.
    steps : int, optional
        The steps per run.
    repeat : int, optional
        The number of runs.
    seed : int, optional
        The seed of the random starts.
    dt : float, optional
        The control period (s).

    Returns
    -------
    dict
        couriers, steps, courier_steps_per_second (wall, median), courier_steps_per_cpu_second (median), runs.
    """
    import statistics
    import time

    rng = np.random.default_rng(seed)
    x, v, _ = sample_savable_starts(BatchController(certificate, 1), couriers, rng)
    wall, cpu = [], []
    for _ in range(repeat):
        batch = BatchController(certificate, couriers)
        t0 = time.process_time()
        result = simulate_batch(batch, x, v, steps * dt, dt, until_settled=False)
        cpu.append(couriers * result.steps / max(time.process_time() - t0, 1e-9))
        wall.append(result.courier_steps_per_second)
    return {
        "couriers": couriers,
        "steps": steps,
        "courier_steps_per_second": statistics.median(wall),
        "courier_steps_per_cpu_second": statistics.median(cpu),
        "runs": wall,
    }
