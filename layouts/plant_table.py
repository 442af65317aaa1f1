"""The `[plant]` table of scenario files: the planar-motor plant (`minifab.control.plant`, docs/plant.md).

Every key is optional (defaults reproduce Table 1 and the real sensor); an empty `[plant]` table selects the default
plant. Errors name the file, the key and the rule broken.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from minifab.control.errors import ControlError
from minifab.control.motors import DERATING_LAWS, MotorGeometry, SkewDerating
from minifab.control.plant import PlantConfig
from minifab.control.sensing import DisturbancePulses, Observer, SensorModel
from minifab.layouts.errors import LayoutError
from minifab.layouts.tables import check_keys, number, vector

__all__ = ["PLANT_KEYS", "parse_plant", "simulate_plant_scenario"]

#: The keys a `[plant]` table may hold (docs/plant.md); any other key is refused.
PLANT_KEYS = {
    "motor_force", "motor_offset", "mass", "inertia", "skew_zero_deg", "derating", "rotate", "substep",
    "quantum", "angle_quantum", "noise", "angle_noise", "observer_bandwidth",
    "disturbance_force", "disturbance_torque", "pulse_duration", "pulse_count", "pulse_window", "seed",
}


def _numbers(table: Mapping, key: str, where: str, length: int, default):
    """A positive number, or a list of `length` positive numbers."""
    if key not in table:
        return default
    value = table[key]
    if isinstance(value, list):
        return vector(value, f"{where}.{key}", length, positive=True)
    x = number(value, f"{where}.{key}", positive=True)
    return (x,) * length


def _nonnegative(table: Mapping, key: str, where: str, default: float) -> float:
    if key not in table:
        return default
    x = number(table[key], f"{where}.{key}")
    if x < 0:
        raise LayoutError(f"{where}.{key}: must be ≥ 0, got {x!r}")
    return x


def _positive(table: Mapping, key: str, where: str, default: float) -> float:
    return number(table[key], f"{where}.{key}", positive=True) if key in table else default


def _integer(table: Mapping, key: str, where: str, default: int) -> int:
    if key not in table:
        return default
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise LayoutError(f"{where}.{key}: must be an integer ≥ 0, got {value!r}")
    return value


def parse_plant(table: Mapping, where: str) -> PlantConfig:
    """PlantConfig from a `[plant]` table; `where` names it in errors, e.g. "scenario.toml [plant]".

    Parameters
    ----------
    table : Mapping
        The `[plant]` table; every key is optional (`PLANT_KEYS`; defaults: Table 1 and the real sensor).
    where : str
        The table's name in errors, e.g. ``"scenario.toml [plant]"``.

    Returns
    -------
    PlantConfig
        The plant: motor geometry, skew derating, sensor, observer, disturbance pulses, substep, rotation, seed.

    Raises
    ------
    LayoutError
        If the table is not a table, holds an unknown key, a value breaks its rule, or the plant model rejects
        the combination.
    """
    if not isinstance(table, Mapping):
        raise LayoutError(f"{where}: must be a table")
    check_keys(table, PLANT_KEYS, where)
    g = MotorGeometry()
    geometry_args = {
        "force_limits": _numbers(table, "motor_force", where, 4, g.force_limits),
        "offsets": _numbers(table, "motor_offset", where, 2, g.offsets),
        "mass": _positive(table, "mass", where, g.mass),
        "inertia": _positive(table, "inertia", where, g.inertia),
    }
    law = table.get("derating", "cos")
    if law not in DERATING_LAWS:
        raise LayoutError(f"{where}.derating: must be one of {', '.join(map(repr, DERATING_LAWS))}, got {law!r}")
    zero = _positive(table, "skew_zero_deg", where, 1.8)
    if zero >= 90:
        raise LayoutError(f"{where}.skew_zero_deg: must be below 90°, got {zero!r}")
    rotate = table.get("rotate", True)
    if not isinstance(rotate, bool):
        raise LayoutError(f"{where}.rotate: must be true or false, got {rotate!r}")
    s = SensorModel()
    window = table.get("pulse_window", [0.0, 0.2])
    window = vector(window, f"{where}.pulse_window", 2)
    if not 0 <= window[0] <= window[1]:
        raise LayoutError(f"{where}.pulse_window: must be [start, end] with 0 ≤ start ≤ end (s), got {list(window)}")
    try:
        return PlantConfig(
            geometry=MotorGeometry(**geometry_args),
            derating=SkewDerating(law, math.radians(zero)),
            sensor=SensorModel(
                quantum=_nonnegative(table, "quantum", where, s.quantum),
                angle_quantum=_nonnegative(table, "angle_quantum", where, s.angle_quantum),
                noise=_nonnegative(table, "noise", where, s.noise),
                angle_noise=_nonnegative(table, "angle_noise", where, s.angle_noise),
            ),
            observer=Observer(_positive(table, "observer_bandwidth", where, Observer().bandwidth)),
            disturbance=DisturbancePulses(
                force=_nonnegative(table, "disturbance_force", where, 0.0),
                torque=_nonnegative(table, "disturbance_torque", where, 0.0),
                duration=_positive(table, "pulse_duration", where, 0.005),
                count=_integer(table, "pulse_count", where, 0),
                window=window,
            ),
            substep=_positive(table, "substep", where, 1e-4),
            rotate=rotate,
            seed=_integer(table, "seed", where, 0),
        )
    except ControlError as error:
        raise LayoutError(f"{where}: {error}") from None


def simulate_plant_scenario(scenario):
    """Certify a scenario for its `[plant]` and run it there: (controller certificate, trace, extra report keys).

    The certificate is the derated one on the shrunk area (`certify_for_plant`); the trace holds the true states, so
    its margins are judged against the scenario's real region.

    Parameters
    ----------
    scenario : Scenario
        A loaded scenario with a `[plant]` table (its `plant` is not None).

    Returns
    -------
    certificate : Certificate
        The controller certificate (derated envelope, shrunk area) the run used.
    trace : Trace
        The run's true states.
    extra : dict
        The report's ``"plant"`` entry: the plant certificate's numbers, motor saturations, disturbance pulses,
        the settle time after the last pulse and the largest estimation errors.

    Raises
    ------
    LayoutError
        If the area and goal cannot be certified for the plant, the start lies within the plant's robustness
        margin of the region's boundary, or the run fails.
    """
    from minifab.control.plant_sim import plant_controller, run_plant, settle_time
    from minifab.control.robustness import certify_for_plant

    plant = scenario.plant
    try:
        pc = certify_for_plant(scenario.domain, scenario.goal, scenario.params, plant, scenario.control_period)
    except ControlError as error:
        raise LayoutError(f"{scenario.path}: area and goal cannot be certified for the [plant]: {error}") from None
    if not pc.start_ok(scenario.x0):
        raise LayoutError(
            f"{scenario.path} [start].x: {scenario.x0} is within the plant's robustness margin of the region's "
            f"boundary (certified area shrunk by {pc.margin.translation:.3g} m / {pc.margin.angle:.3g} rad)"
        )
    try:
        run = run_plant(plant_controller(pc), plant, scenario.x0, scenario.v0, scenario.duration,
                        scenario.control_period, plant.seed)
    except ControlError as error:
        raise LayoutError(f"{scenario.path} [start]: {error}") from None
    pos_err, vel_err = run.max_estimation_error()
    extra = {
        "plant": {
            **pc.as_dict(),
            "motor_saturations": run.saturations,
            "pulses": [[t0, t1, list(a)] for t0, t1, a in run.pulses],
            "settled_after_pulses": settle_time(run.trace, scenario.goal, after=run.last_pulse_end),
            "max_estimation_error": {"x": pos_err.tolist(), "v": vel_err.tolist()},
        }
    }
    return pc.certificate, run.trace, extra
