"""Controller and courier parameters, defaulting to Table 1 of the paper."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from minifab.control.envelope import TABLE1_ENVELOPE, Envelope
from minifab.control.errors import ControlError

__all__ = ["DEFAULT_PARAMS", "ControllerParams"]


def _triple(name: str, value) -> tuple[float, float, float]:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)) or not np.all(arr > 0):
        raise ControlError(f"{name} must be 3 positive finite numbers (x, y, θ), got {value!r}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


@dataclass(frozen=True)
class ControllerParams:
    """Parameters of the hybrid controller (Table 1 defaults).

    Parameters
    ----------
    k : float, optional
        Velocity regulation gain of eq. (11), 1/s.
    alpha : tuple of 3 float, optional
        α_i of eq. (9) (m, m, rad).
    vstar : tuple of 3 float, optional
        Diagonal of V* of eq. (10) before certification scales it.
    velocity_norm : tuple of 3 float, optional
        Diagonal of V in ‖ẋ‖_V of eq. (3).
    eps_s : float, optional
        ε_s of eq. (31) as a fraction of full capacity.
    field : str, optional
        The velocity field family ("paper" is eq. (9), "fast" `minifab.control.fast_field.FastField`).
    envelope : Envelope, optional
        The acceleration envelope Υ of eq. (4) (Table 1's by default).

    Raises
    ------
    ControlError
        If k or eps_s is not positive and finite, or alpha, vstar, velocity_norm are not 3 positive finite numbers.
    """

    k: float = 800.0
    alpha: tuple[float, float, float] = (0.05, 0.02, 0.01)
    vstar: tuple[float, float, float] = (1.0, 1.0, 0.5)
    velocity_norm: tuple[float, float, float] = (1.0, 1.0, 4.0)
    eps_s: float = 1e-4
    field: str = "paper"
    envelope: Envelope = dataclasses.field(default=TABLE1_ENVELOPE)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.k) and self.k > 0):
            raise ControlError(f"k must be a positive finite gain, got {self.k!r}")
        if not (np.isfinite(self.eps_s) and self.eps_s > 0):
            raise ControlError(f"eps_s must be a positive finite number of seconds, got {self.eps_s!r}")
        object.__setattr__(self, "alpha", _triple("alpha", self.alpha))
        object.__setattr__(self, "vstar", _triple("vstar", self.vstar))
        object.__setattr__(self, "velocity_norm", _triple("velocity_norm", self.velocity_norm))
        object.__setattr__(self, "k", float(self.k))


DEFAULT_PARAMS = ControllerParams()
