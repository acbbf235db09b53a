"""Closed-loop agreement of two controller models within derived tolerances.

Float64 and float32 controllers see identical float32 measurements, so every
difference between their closed loops is controller rounding: relative 2^-24 per
operation and about 100 operations per step. The loops contract (TD |lambda| =
|1 - R Ts + i R Ts| = 0.905 for R Ts = 0.1, sliding 1 - k2 Ts = 0.5, V1 decreasing), so a
per-step perturbation persists for about 1/(1 - 0.905) = 10.5 steps. Hence

    K = 10.5 * 100 * 2^-24 = 6.3e-5 (relative)
    tracking errors (xe, ye, ex, ey, thetae) <= K * max(max |error|, 1)
    applied torques                          <= K * peak |tau|
    absolute positions (x, y, xr, yr)        <= steps * ulp(max |x|)

the last because each float32 reference step rounds xr, yr by at most one ulp, and the
robot follows its own reference. Metrics of the errors agree to the error bound,
torque metrics to 10 K relative.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .metrics import run_metrics
from .runio import with_mode_names

K = 10.5 * 100 * 2.0 ** -24


@dataclass(frozen=True)
class Check:
    quantity: str
    measured: float
    bound: float

    @property
    def ok(self) -> bool:
        return bool(self.measured <= self.bound)

    def __str__(self) -> str:
        return f"{self.quantity:14s} {self.measured:10.3g} <= {self.bound:10.3g}  {'ok' if self.ok else 'FAIL'}"


def closed_loop_agreement(ref: dict[str, np.ndarray], other: dict[str, np.ndarray]) -> list[Check]:
    """Checks of run ``other`` against reference run ``ref`` (one robot's columns)."""
    def dmax(f):
        return float(np.max(np.abs(np.asarray(ref[f], float) - np.asarray(other[f], float))))

    def amax(*fs):
        return max(float(np.max(np.abs(np.asarray(ref[f], float)))) for f in fs)

    steps = len(ref["k"])
    err_bound = K * max(amax("xe", "ye", "thetae"), 1.0)
    tau_bound = K * amax("tauL", "tauR")
    pos_bound = steps * float(np.spacing(np.float32(amax("x", "y", "xr", "yr"))))
    checks = [Check(f, dmax(f), err_bound) for f in ("xe", "ye", "ex", "ey", "thetae")]
    checks += [Check(f, dmax(f), tau_bound) for f in ("tauL", "tauR")]
    checks += [Check(f, dmax(f), pos_bound) for f in ("x", "y", "xr", "yr")]
    ma, mb = run_metrics(with_mode_names(ref)), run_metrics(with_mode_names(other))
    for key in ("xe_rms", "xe_std", "ye_rms", "ye_std", "thetae_rms", "thetae_std"):
        checks.append(Check(key, abs(ma[key] - mb[key]), err_bound))
    for key in ("peak_tau", "effort", "eso_peak_v", "eso_peak_w"):
        checks.append(Check(key + " (rel)", abs(ma[key] - mb[key]) / max(abs(ma[key]), 1e-300), 10 * K))
    return checks
