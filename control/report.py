"""The JSON report of a simulated run (`minifab sim`, reused by `sim-route`)."""

from __future__ import annotations

import numpy as np

from minifab.control.certify import Certificate
from minifab.control.simulate import Trace

__all__ = ["run_report"]


def run_report(trace: Trace, certificate: Certificate, *, goal=None, domain=None) -> dict:
    """The keys documented for `minifab sim`: modes, switches, settled_at, max_upsilon, max_velocity_norm,
    min_boundary_margin, final, certificate (plus a few diagnostics).

    Parameters
    ----------
    trace : Trace
        The run.
    certificate : Certificate
        The certificate the run was controlled with.
    goal : sequence of 3 float or None, optional
        The goal settling is judged at (None: the certificate's).
    domain : ConvexDomain or None, optional
        The area the boundary margin is measured in (None: the certificate's).

    Returns
    -------
    dict
        The report, JSON-ready.
    """
    goal = certificate.goal if goal is None else goal
    domain = certificate.domain if domain is None else domain
    switches = trace.switches()
    return {
        "modes": [code for _, code in switches],
        "switches": [[t, code] for t, code in switches],
        "settled_at": trace.settled_at(goal),
        "max_upsilon": float(np.max(trace.upsilon)) if len(trace.upsilon) else 0.0,
        "max_velocity_norm": float(np.max(trace.velocity_norms(certificate.params.velocity_norm))),
        "min_boundary_margin": float(np.min(trace.boundary_margins(domain))),
        "final": {"x": [float(c) for c in trace.final_x], "v": [float(c) for c in trace.final_v]},
        "certificate": certificate.as_dict(),
        "duration": float(len(trace.t) * trace.dt),
        "control_period": trace.dt,
        "steps": len(trace.t),
    }
