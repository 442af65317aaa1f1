"""The hybrid controller of `minifab.control.hybrid`, vectorised over M couriers (numpy).

Its batched simulator is `minifab.control.batch_sim`.

`BatchController.step(x, v)` applies, to every row of (M, 3) arrays, the same sequencing and formulas as
`HybridController.step`: stop Φ_S (its plan fixed at activation, planned per courier by the scalar
`StopController`; its command vectorised), join Φ_J (22)–(31), velocity Φ_V (11) with the exact σ, the final
saturation guard, and the monotone mode sequence s → j → vw/v. Every branch is evaluated for all couriers and
selected with masks. Couriers may share one certificate (fast path: plain matrix products) or each have its own
(faces padded to a common count). The feed-forward Dv̂ ẋ is the diagonal times ẋ for separable fields and
`jacobian_product` for the direct field (`feedforward_t`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from minifab.control import hybrid as _hybrid
from minifab.control.certify import Certificate
from minifab.control.errors import StartError
from minifab.control.hybrid import ZERO_FIELD

__all__ = [
    "JOIN", "MODE_NAMES", "NONE", "RANK", "STOP", "VW", "BatchController", "BatchOutput", "V",
]

#: Integer mode codes of the batch (NONE: not yet activated).
NONE, STOP, JOIN, VW, V = -1, 0, 1, 2, 3
MODE_NAMES = {STOP: "s", JOIN: "j", VW: "vw", V: "v"}
#: Sequencing rank (s → j → v): vw and v share a rank, as in `hybrid.MODE_RANK`.
RANK = np.array([0, 1, 2, 2])
#: Padding offset of a face that does not exist for a courier (β is then huge; its normal is zero).
_PAD_OFFSET = -1e300


@dataclass(frozen=True)
class BatchOutput:
    """One batched control step: (M, 3) commands, (M,) mode codes and scalings (as `hybrid.ControlOutput`).

    Parameters
    ----------
    u : ndarray, shape (M, 3)
        The commands ((3, M) from `BatchController.step_t`).
    mode : ndarray of int8, shape (M,)
        The mode codes (`STOP`, `JOIN`, `VW`, `V`).
    upsilon : ndarray, shape (M,)
        Υ(u) of eq. (4).
    sigma : ndarray, shape (M,)
        σ of (11) (1 outside Φ_V).
    sigma_a : ndarray, shape (M,)
        σ_a = Σδ_i of (25) (Φ_J only, else 0).
    sigma_b : ndarray, shape (M,)
        σ_b of (27) (Φ_J only, else 0).
    sigma_s : ndarray, shape (M,)
        σ_s of (31) (Φ_J only, else 0).
    zeta : ndarray, shape (M,)
        ζ of (13).
    saturated : ndarray of bool, shape (M,)
        Whether the final saturation guard fired.
    """

    u: np.ndarray
    mode: np.ndarray
    upsilon: np.ndarray
    sigma: np.ndarray
    sigma_a: np.ndarray
    sigma_b: np.ndarray
    sigma_s: np.ndarray
    zeta: np.ndarray
    saturated: np.ndarray


class BatchController:
    """M couriers under the hybrid law; `certificates` is one shared Certificate (with `count`) or one per courier.

    Internally states are (3, M) (one row per axis) so that every sum over axes is elementwise and every max over
    faces is over the outer axis of a (faces, M) array; `step` takes and returns (M, 3) arrays, `step_t` the
    transposed layout.

    Parameters
    ----------
    certificates : Certificate or sequence of Certificate
        One certificate shared by all couriers (fast path), or one per courier.
    count : int or None, optional
        The number M of couriers, ≥ 1, for a shared certificate (ignored for a sequence).

    Raises
    ------
    ValueError
        If a shared certificate comes without count ≥ 1, or the sequence is empty.
    """

    def __init__(self, certificates: Certificate | Sequence[Certificate], count: int | None = None) -> None:
        if isinstance(certificates, Certificate):
            if count is None or count < 1:
                raise ValueError("a shared certificate needs count ≥ 1 couriers")
            certs = [certificates]
            self.count = int(count)
            self.shared = True
        else:
            certs = list(certificates)
            if not certs:
                raise ValueError("need at least one certificate")
            self.count = len(certs)
            self.shared = False
        self.certificates = certs
        M = self.count

        def column(values) -> np.ndarray:
            arr = np.asarray(values, dtype=float)
            return np.broadcast_to(arr, (M,)).copy() if len(arr) == 1 else arr

        def rows(values) -> np.ndarray:  # (3, M)
            arr = np.asarray(values, dtype=float).T
            return np.ascontiguousarray(np.broadcast_to(arr, (3, M))) if arr.shape[1] == 1 else arr

        self.k = column([c.params.k for c in certs])
        self.eps_v = column([c.eps_v for c in certs])
        self.eps_w = column([c.eps_w for c in certs])
        self.eps_s = column([c.params.eps_s for c in certs])
        self.clearance_rate = column([c.clearance_rate for c in certs])
        self.Vt = rows([c.params.velocity_norm for c in certs])
        self.goal_t = rows([c.goal for c in certs])
        if self.shared:
            c = certs[0]
            self.Q = np.asarray(c.params.envelope.q, dtype=float)  # (12, 3)
            self.L = np.asarray(c.domain.normals, dtype=float)  # (N, 3)
            self.c = np.asarray(c.domain.offsets, dtype=float)[:, None]  # (N, 1)
            self.acc = (1.0 / np.max(self.L @ self.Q.T, axis=1))[:, None]  # 1/Υ(l_i), (N, 1)
            self.groups = [(c.field, slice(None))]
        else:
            n = max(c.domain.face_count for c in certs)
            self.Q = np.stack([np.asarray(c.params.envelope.q, dtype=float) for c in certs], axis=-1)  # (12, 3, M)
            self.L = np.zeros((n, 3, M))
            self.c = np.full((n, M), _PAD_OFFSET)
            self.acc = np.ones((n, M))
            for m, cert in enumerate(certs):
                N = cert.domain.face_count
                self.L[:N, :, m] = cert.domain.normals
                self.c[:N, m] = cert.domain.offsets
                self.acc[:N, m] = 1.0 / np.max(cert.domain.normals @ cert.params.envelope.q.T, axis=1)
            self.groups = self._field_groups(certs)
        self.separable = all(f.separable for f, _ in self.groups)
        self._stoppers: list | None = None
        self.stop_kind = np.zeros(M, dtype=np.int8)  # 0 straight, 1 axes
        self.stop_accel = np.zeros((3, M))
        self.stop_frame = np.tile(np.array([[1.0], [0.0]]), (1, M))  # axes plans: (cos φ, sin φ) of their frame
        self.mode = np.full(M, NONE, dtype=np.int8)
        self.saturations = np.zeros(M, dtype=np.int64)

    @property
    def goal(self) -> np.ndarray:
        """The couriers' goals, (M, 3)."""
        return self.goal_t.T

    @property
    def V(self) -> np.ndarray:
        """The diagonals of the couriers' velocity norms V of eq. (3), (M, 3)."""
        return self.Vt.T

    @staticmethod
    def _field_groups(certs):
        groups: dict[int, tuple] = {}
        for m, cert in enumerate(certs):
            key = id(cert)
            if key not in groups:
                groups[key] = (cert.field, [])
            groups[key][1].append(m)
        return [(f, np.asarray(idx)) for f, idx in groups.values()]

    def reset(self) -> None:
        """Forget every courier's mode: the next step activates afresh."""
        self.mode[:] = NONE

    # --- vectorised pieces (transposed layout: (3, M) in, (faces, M) out) ------------------------------------
    def _dot(self, A: np.ndarray, u: np.ndarray) -> np.ndarray:
        if A.ndim == 2:
            return A @ u
        return A[:, 0] * u[0] + A[:, 1] * u[1] + A[:, 2] * u[2]

    def faces_dot_t(self, u: np.ndarray) -> np.ndarray:
        """q_iᵀu, (12, M).

        Parameters
        ----------
        u : ndarray, shape (3, M)
            The couriers' accelerations, one row per axis.

        Returns
        -------
        ndarray, shape (12, M)
            q_iᵀu per face and courier.
        """
        return self._dot(self.Q, u)

    def upsilon_t(self, u: np.ndarray) -> np.ndarray:
        """Υ(u) of eq. (4), (M,).

        Parameters
        ----------
        u : ndarray, shape (3, M)
            The couriers' accelerations, one row per axis.

        Returns
        -------
        ndarray, shape (M,)
            Υ(u) per courier.
        """
        return np.max(self._dot(self.Q, u), axis=0)

    def betas_t(self, x: np.ndarray) -> np.ndarray:
        """β_i(x) of eq. (7), (N, M).

        Parameters
        ----------
        x : ndarray, shape (3, M)
            The couriers' positions, one row per axis.

        Returns
        -------
        ndarray, shape (N, M)
            β_i(x) per face and courier (padded faces: huge).
        """
        return self._dot(self.L, x) - self.c

    def field_t(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """v̂(x) and the diagonal of Dv̂(x), (3, M) each (the diagonal is None, or NaN columns, for a non-separable
        field: see `feedforward_t`).

        Parameters
        ----------
        x : ndarray, shape (3, M)
            The couriers' positions, one row per axis.

        Returns
        -------
        velocity : ndarray, shape (3, M)
            v̂(x) per courier.
        slope : ndarray, shape (3, M)
            ∂v̂_j/∂x_j per courier.
        """
        if len(self.groups) == 1:
            f = self.groups[0][0]
            return f.velocity(x.T).T, (f.slope(x.T).T if f.separable else None)
        vh, dv = np.empty_like(x), np.empty_like(x)
        for f, idx in self.groups:
            vh[:, idx] = f.velocity(x[:, idx].T).T
            dv[:, idx] = f.slope(x[:, idx].T).T if f.separable else np.nan
        return vh, dv

    def feedforward_t(self, x: np.ndarray, v: np.ndarray, dv: np.ndarray | None) -> np.ndarray:
        """Dv̂(x) ẋ, (3, M): the diagonal `dv` times ẋ for separable fields, `jacobian_product` for the others.

        Parameters
        ----------
        x : ndarray, shape (3, M)
            The couriers' positions, one row per axis.
        v : ndarray, shape (3, M)
            The couriers' velocities, one row per axis.
        dv : ndarray or None
            The diagonal of Dv̂ from `field_t` (None or NaN columns for non-separable fields).

        Returns
        -------
        ndarray, shape (3, M)
            Dv̂(x) ẋ per courier.
        """
        if len(self.groups) == 1:
            f = self.groups[0][0]
            return dv * v if f.separable else f.jacobian_product(x.T, v.T).T
        out = dv * v
        for f, idx in self.groups:
            if not f.separable:
                out[:, idx] = f.jacobian_product(x[:, idx].T, v[:, idx].T).T
        return out

    def _deltas(self, v: np.ndarray, betas: np.ndarray) -> np.ndarray:
        """δ_i of (25), (N, M): 0 for faces not approached, ∞ for a face approached at β ≤ 0."""
        s = -self._dot(self.L, v)
        with np.errstate(divide="ignore", invalid="ignore"):
            d = (1.0 + _hybrid.AVOID_MARGIN) * s * s / (2.0 * self.acc) / betas
        return np.where(s > 0.0, np.where(betas > 0.0, d, np.inf), 0.0)

    @staticmethod
    def _decompose(vh: np.ndarray, v: np.ndarray):
        """ζ, w and v̂ᵀv̂ of (13), with ζ := 0, w := ẋ where v̂ᵀv̂ ≤ ZERO_FIELD."""
        nn = vh[0] * vh[0] + vh[1] * vh[1] + vh[2] * vh[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            zeta = np.where(nn <= ZERO_FIELD, 0.0, (vh[0] * v[0] + vh[1] * v[1] + vh[2] * v[2]) / nn)
        return zeta, v - zeta * vh, nn

    def _vnorm2(self, v: np.ndarray) -> np.ndarray:
        V = self.Vt
        return V[0] * v[0] * v[0] + V[1] * v[1] * v[1] + V[2] * v[2] * v[2]

    def _codes(self, v, betas, vh, zeta, w):
        """Velocity-domain code (V, VW or NONE) and the basic (3), (5) membership, per courier."""
        margin = np.min(betas, axis=0)
        vn2 = self._vnorm2(v)
        self.last_margin, self.last_vnorm2 = margin, vn2  # reused by simulate_batch's statistics
        basic = (margin >= 0.0) & (np.sqrt(vn2) <= 1.0)
        wn = np.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
        d = v - vh
        dd = 0.5 * (d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        ok = basic & ~(margin < wn / self.clearance_rate)
        code = np.where(ok & (dd < self.eps_v), V,
                        np.where(ok & (zeta >= 0.0) & (zeta <= 1.0) & (wn < self.eps_w), VW, NONE))
        return code, basic

    # --- (M, 3) conveniences ------------------------------------------------------------------------------------
    def upsilon(self, u) -> np.ndarray:
        """Υ(u) of eq. (4) per courier.

        Parameters
        ----------
        u : array_like, shape (M, 3)
            The couriers' accelerations.

        Returns
        -------
        ndarray, shape (M,)
            Υ(u) per courier.
        """
        return self.upsilon_t(np.asarray(u, dtype=float).T)

    def betas(self, x) -> np.ndarray:
        """β_i(x), (M, N).

        Parameters
        ----------
        x : array_like, shape (M, 3)
            The couriers' positions.

        Returns
        -------
        ndarray, shape (M, N)
            β_i(x) per courier and face.
        """
        return self.betas_t(np.asarray(x, dtype=float).T).T

    def classify(self, x, v) -> np.ndarray:
        """The controller `step` activates per state: V, VW, JOIN (only where join accepts), STOP or NONE
        (unsavable), as `HybridController.classify`.

        Parameters
        ----------
        x : array_like, shape (M, 3)
            The couriers' positions.
        v : array_like, shape (M, 3)
            The couriers' velocities.

        Returns
        -------
        ndarray of int8, shape (M,)
            The mode code per courier.
        """
        x, v = np.asarray(x, dtype=float), np.asarray(v, dtype=float)
        xt, vt = x.T, v.T
        betas = self.betas_t(xt)
        vh, _ = self.field_t(xt)
        zeta, w, _ = self._decompose(vh, vt)
        code, basic = self._codes(vt, betas, vh, zeta, w)
        sigma_a = np.sum(self._deltas(vt, betas), axis=0)
        join = self._join_accepts(basic & (sigma_a < 1.0), self.last_vnorm2, sigma_a)  # as at activation
        out = np.where(code != NONE, code, np.where(join, JOIN, NONE)).astype(np.int8)
        for m in np.flatnonzero(out == NONE):
            if self._stopper(int(m)).plan(x[m], v[m]) is not None:
                out[m] = STOP
        return out

    def _stopper(self, m: int):
        if self._stoppers is None:
            from minifab.control.stop import StopController

            self._stoppers = [StopController.from_certificate(c) for c in self.certificates]
        return self._stoppers[0 if self.shared else m]

    # --- the hybrid law --------------------------------------------------------------------------------------
    def step(self, x, v) -> BatchOutput:
        """One control step for every courier, (M, 3) states (the sequencing of `HybridController.step`).

        Parameters
        ----------
        x : array_like, shape (M, 3)
            The couriers' positions.
        v : array_like, shape (M, 3)
            The couriers' velocities.

        Returns
        -------
        BatchOutput
            Commands (M, 3), modes and scalings.

        Raises
        ------
        StartError
            If a courier's first state is unsavable.
        """
        out = self.step_t(np.asarray(x, dtype=float).T, np.asarray(v, dtype=float).T)
        return BatchOutput(out.u.T, out.mode, out.upsilon, out.sigma, out.sigma_a, out.sigma_b, out.sigma_s,
                           out.zeta, out.saturated)

    def step_t(self, x: np.ndarray, v: np.ndarray) -> BatchOutput:
        """`step` on (3, M) states; the returned u is (3, M).

        Parameters
        ----------
        x : ndarray, shape (3, M)
            The couriers' positions, one row per axis.
        v : ndarray, shape (3, M)
            The couriers' velocities, one row per axis.

        Returns
        -------
        BatchOutput
            Commands (3, M), modes and scalings.

        Raises
        ------
        StartError
            If a courier's first state is unsavable.
        """
        mode = self.mode
        betas = self.betas_t(x)
        vh, dv = self.field_t(x)
        zeta, w, nn = self._decompose(vh, v)
        code, basic = self._codes(v, betas, vh, zeta, w)
        deltas = self._deltas(v, betas)
        sigma_a = np.sum(deltas, axis=0)
        in_join = basic & (sigma_a < 1.0)

        deciding = mode <= JOIN  # None, s or j: re-check the domains
        to_velocity = ~deciding | (code != NONE)
        accepts = self._join_accepts(in_join, self.last_vnorm2, sigma_a)
        stopping = (mode != JOIN) & ~accepts  # at activation as from Φ_S (`HybridController.step`)
        to_stop = deciding & (code == NONE) & stopping
        to_join = deciding & (code == NONE) & ~to_stop
        fresh = to_stop & (mode == NONE)
        if fresh.any():
            self._plan_stops(np.flatnonzero(fresh), x, v, betas)

        # Φ_V (11) with the exact σ.
        d = v - vh
        in_nv = 0.5 * (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) < self.eps_v
        zc = np.clip(zeta, 0.0, 1.0)
        if self.separable:
            f = zc * dv * v  # the scalar controller's (ζ_c ∂v̂_j/∂x_j) ẋ_j, bit for bit
        else:
            f = zc * self.feedforward_t(x, v, dv)
        qd = self._dot(self.Q, d)
        qf = self._dot(self.Q, f)
        with np.errstate(divide="ignore", invalid="ignore"):
            limit = np.where(qd < 0.0, (1.0 - qf) / (-self.k * qd), np.inf)
        sigma = np.maximum(np.minimum(1.0, np.min(limit, axis=0)), 0.0)
        u = f - (self.k * sigma) * d
        sigma = np.where(to_velocity, sigma, 1.0)
        zeta_out = np.where(to_velocity, zeta, 0.0)
        sa = np.zeros(self.count)
        sb = np.zeros(self.count)
        ss = np.zeros(self.count)

        if to_join.any():  # Φ_J (22)–(31)
            uj, sbj, ssj, zj = self._join(v, deltas, sigma_a, vh, zeta, w, nn)
            u = np.where(to_join, uj, u)
            sb = np.where(to_join, sbj, sb)
            ss = np.where(to_join, ssj, ss)
            zeta_out = np.where(to_join, zj, zeta_out)
            sa = np.where(to_join, sigma_a, sa)
        if to_stop.any():  # Φ_S: the fixed plan's command
            u = np.where(to_stop, self._stop_command(v), u)

        new_mode = np.where(to_velocity, np.where(in_nv, V, VW), np.where(to_stop, STOP, JOIN)).astype(np.int8)
        self.mode = new_mode

        ups = self.upsilon_t(u)
        saturated = ups > 1.0 + 1e-12
        if saturated.any():
            u = np.where(saturated, u / np.where(saturated, ups, 1.0), u)
            ups = np.where(saturated, 1.0, ups)
            self.saturations += saturated
        return BatchOutput(u, new_mode, ups, sigma, sa, sb, ss, zeta_out, saturated)

    def _join_accepts(self, in_join, vnorm2, sigma_a) -> np.ndarray:
        """`HybridController.join_accepts`: Φ_S hands over to Φ_J in the join domain once ‖ẋ‖_V ≤ HANDOVER_SPEED
        or Σδ ≤ HANDOVER_DELTA."""
        speed = getattr(_hybrid, "HANDOVER_SPEED", 0.0)
        delta = getattr(_hybrid, "HANDOVER_DELTA", -1.0)
        return in_join & ((np.sqrt(vnorm2) <= speed) | (sigma_a <= delta))

    def _join(self, v, deltas, sigma_a, vh, zeta, w, nn):
        """Φ_J for all couriers: (u, σ_b, σ_s, ζ reported), (3, M) layout."""
        finite = np.isfinite(sigma_a)
        weights = np.where(np.isfinite(deltas), deltas * self.acc, 0.0)  # (N, M)
        if self.L.ndim == 2:
            ua = self.L.T @ weights
        else:
            ua = np.sum(self.L * weights[:, None, :], axis=0)
        over = sigma_a >= 1.0
        with np.errstate(divide="ignore", invalid="ignore"):
            u_over = np.where(finite, ua / sigma_a, 0.0)
        if not np.all(finite):  # on or past a face while approaching it: push back along those faces' normals
            hit = np.isinf(deltas)  # (N, M)
            pushes = np.where(hit, self.acc, 0.0)
            count = np.maximum(np.sum(hit, axis=0), 1)
            push = (self.L.T @ pushes if self.L.ndim == 2 else np.sum(self.L * pushes[:, None, :], axis=0)) / count
            u_over = np.where(finite, u_over, push)
        brake = ~((zeta >= 0.0) & (zeta <= 1.0))
        # −ẋ/Υ(ẋ) on ẋ/‖ẋ‖∞ (as the scalar law): a tiny ẋ cannot overflow into inf·0 = NaN.
        m = np.max(np.abs(v), axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            vn = np.where(m > 0.0, v / np.where(m > 0.0, m, 1.0), 0.0)
        ups_n = self.upsilon_t(vn)
        brake_on = brake & (m > 0.0)
        sigma_b = np.where(brake_on, 1.0 - sigma_a, 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            g = np.where(brake_on, sigma_b / np.where(brake_on, ups_n, 1.0), 0.0)
        u_brake = ua - g * vn
        # Steering (28)–(30).
        V = self.Vt
        us = -w
        metric = ((V[0] * v[0] * us[0] + V[1] * v[1] * us[1] + V[2] * v[2] * us[2]) >= 0.0) & (nn > ZERO_FIELD)
        vv = V[0] * vh[0] * vh[0] + V[1] * vh[1] * vh[1] + V[2] * vh[2] * vh[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(metric, (V[0] * vh[0] * v[0] + V[1] * vh[1] * v[1] + V[2] * vh[2] * v[2]) / vv, 0.0)
        us = np.where(metric, r * vh - v, us)
        ups_s = self.upsilon_t(us)
        rest = 1.0 - sigma_a
        with np.errstate(divide="ignore", invalid="ignore"):
            sigma_s = np.where(ups_s > self.eps_s, rest / ups_s, ups_s / (self.eps_s * self.eps_s) * rest)
        sigma_s = np.where(brake, 0.0, sigma_s)
        u_steer = ua + sigma_s * us
        u = np.where(over, u_over, np.where(brake, u_brake, u_steer))
        return (u, np.where(over, 0.0, sigma_b), np.where(over, 0.0, sigma_s), np.where(over, 0.0, zeta))

    def _plan_stops(self, idx, x, v, betas) -> None:
        for m in idx:
            m = int(m)
            plan = self._stopper(m).plan(x[:, m], v[:, m])
            if plan is None:
                raise StartError(
                    f"courier {m}: start x={tuple(x[:, m])}, v={tuple(v[:, m])} is unsavable: outside every "
                    f"controller's domain (min β={float(np.min(betas[:, m])):.3g})"
                )
            self.stop_kind[m] = 0 if plan.kind == "straight" else 1
            self.stop_accel[:, m] = plan.accel
            self.stop_frame[:, m] = getattr(plan, "frame", (1.0, 0.0))

    def _stop_command(self, v):
        """Φ_S's command (`StopController.command`): straight −ẋ·min(K, 1/Υ(ẋ)); axes −clip(K ẋ, ±a) in the plan's
        frame (translation rotated by φ)."""
        K = self.k
        ups = self.upsilon_t(v)
        g = np.where(ups * K <= 1.0, K, 1.0 / np.where(ups > 0, ups, 1.0))
        a = self.stop_accel
        c, sn = self.stop_frame
        b0 = np.clip(K * (c * v[0] + sn * v[1]), -a[0], a[0])
        b1 = np.clip(K * (-sn * v[0] + c * v[1]), -a[1], a[1])
        b2 = np.clip(K * v[2], -a[2], a[2])
        axes = np.array([-(c * b0 - sn * b1), -(sn * b0 + c * b1), -b2])
        return np.where(self.stop_kind == 0, -g * v, axes)


