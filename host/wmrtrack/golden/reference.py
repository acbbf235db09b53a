"""Reference trajectory generator (SPEC §4), in the controller's numeric mode.

A virtual unicycle ``(xr, yr, thetar)`` driven by ``(vr(t), omegar(t))``. Each step
advances it by the exact arc for velocities held constant over ``Ts``, written in
chord form so that it stays well conditioned for small turns::

    delta = omegar Ts,  h = delta / 2
    chord = vr Ts sin(h)/h            (vr Ts when |delta| < 1e-6: straight segment)
    phi   = thetar + h                (thetar on a straight segment)
    xr += chord cos(phi);  yr += chord sin(phi);  thetar = wrap(thetar + delta)

``thetar`` stays in (-pi, pi] so no angle grows without bound in float32.
Times are ``t = n Ts`` with the integer ``n`` of steps since RUN; periodic kinds use
the phase ``frac(t / period)`` (integer part by truncation, t >= 0).
"""

from __future__ import annotations

import numpy as np

from ..config import ReferenceConfig
from .numerics import Numerics


class Reference:
    """The generator's constants and state for N robots (arrays of shape (N,))."""

    def __init__(self, cfg: ReferenceConfig, Ts: float, num: Numerics, n: int):
        self.cfg, self.num, self.n = cfg, num, n
        c = num.c
        self.kind = cfg.kind
        self.Ts = c(Ts)
        self.v = c(cfg.v)
        self.omega = c(cfg.omega)
        self.omega0 = c(cfg.omega0)
        self.two_pi = c(2.0 * np.pi)
        self.straight_limit = c(1e-6)
        # Derived constants, computed once in the mode's arithmetic.
        if cfg.kind == "figure8":
            self.period = c(cfg.period)
        elif cfg.kind == "square":
            self.turn_rate = c(cfg.turn_rate)
            self.side_time = c(cfg.side) / self.v
            self.period = self.side_time + c(np.pi / 2.0) / self.turn_rate
        self.reset()

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Back to the initial pose (for all robots, or where ``mask`` is True)."""
        num, cfg = self.num, self.cfg
        x0 = num.arr(np.full(self.n, cfg.x0))
        y0 = num.arr(np.full(self.n, cfg.y0))
        th0 = num.wrap(num.arr(np.full(self.n, cfg.theta0)))
        if mask is None:
            self.xr, self.yr, self.thetar = x0, y0, th0
        else:
            self.xr = np.where(mask, x0, self.xr)
            self.yr = np.where(mask, y0, self.yr)
            self.thetar = np.where(mask, th0, self.thetar)

    def _phase(self, t: np.ndarray) -> np.ndarray:
        """Time within the current period, in [0, period)."""
        u = t / self.period
        return (u - self.num.trunc_nonneg(u)) * self.period

    def velocities(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(vr, omegar) at time t >= 0 (s since RUN)."""
        num = self.num
        zero = num.c(0.0)
        ones = np.ones_like(t)
        if self.kind == "circle":
            return self.v * ones, self.omega * ones
        if self.kind == "line":
            return self.v * ones, zero * ones
        if self.kind == "figure8":
            frac = self._phase(t) / self.period
            return self.v * ones, self.omega0 * num.sin(self.two_pi * frac)
        if self.kind == "square":
            on_side = self._phase(t) < self.side_time
            return np.where(on_side, self.v, zero), np.where(on_side, zero, self.turn_rate)
        raise AssertionError(f"unvalidated reference kind {self.kind!r}")

    def advance(self, vr: np.ndarray, omegar: np.ndarray, mask: np.ndarray) -> None:
        """Exact-arc step over Ts, applied where ``mask`` is True."""
        num = self.num
        delta = omegar * self.Ts
        h = delta * num.c(0.5)
        straight = np.abs(delta) < self.straight_limit
        sinc = np.where(straight, num.c(1.0), num.sin(h) / np.where(straight, num.c(1.0), h))
        chord = vr * self.Ts * sinc
        sphi, cphi = num.sincos(np.where(straight, self.thetar, self.thetar + h))
        xr = self.xr + chord * cphi
        yr = self.yr + chord * sphi
        thr = num.wrap(self.thetar + delta)
        self.xr = np.where(mask, xr, self.xr)
        self.yr = np.where(mask, yr, self.yr)
        self.thetar = np.where(mask, thr, self.thetar)
