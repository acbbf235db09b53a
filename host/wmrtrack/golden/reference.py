"""Reference trajectory generator (design §4), in the controller's numeric mode.

A virtual unicycle ``(xr, yr, thetar)`` driven by ``(vr(t), omegar(t))``. Each step
advances it by the exact arc for velocities held constant over ``Ts``, written in
chord form so that it stays well conditioned for small turns::

    delta = omegar Ts,  h = delta / 2
    chord = vr Ts sin(h)/h            (vr Ts when |delta| < 1e-6: straight segment)
    phi   = thetar + h                (thetar on a straight segment)
    xr += chord cos(phi);  yr += chord sin(phi);  thetar = wrap(thetar + delta)

``thetar`` stays in (-pi, pi] so no angle grows without bound in float32.
Velocities are functions of the integer ``n`` of steps since RUN (t = n Ts):
``figure8`` uses the phase frac(t / period) (integer part by truncation, t >= 0);
``square`` is scheduled in whole steps, a side lasting round(side / (v Ts)) steps and a
turn round((pi/2) / (turn_rate Ts)) steps, with v and turn_rate adjusted so that each
side is exactly ``side`` long and each turn exactly pi/2 (no boundary ever falls
between two roundings, and the square closes).
"""

from __future__ import annotations

import numpy as np

from ..config import ReferenceConfig
from ..numerics import STRAIGHT_LIMIT, Numerics, whole_steps


class Reference:
    """The generator's constants and state for N robots (arrays of shape (N,))."""

    #: what ``advance`` and ``reset`` write
    STATE_ATTRS = ("xr", "yr", "thetar")

    def __init__(self, cfg: ReferenceConfig, Ts: float, num: Numerics, n: int):
        self.cfg, self.num, self.n = cfg, num, n
        c = num.c
        self.kind = cfg.kind
        self.Ts = c(Ts)
        self.v = c(cfg.v)
        self.omega = c(cfg.omega)
        self.omega0 = c(cfg.omega0)
        self.two_pi = c(2.0 * np.pi)
        self.straight_limit = c(STRAIGHT_LIMIT)
        # Derived constants, computed once in the mode's arithmetic.
        if cfg.kind == "figure8":
            self.period = c(cfg.period)
        elif cfg.kind == "square":
            self.side_steps = whole_steps(num, c(cfg.side) / (self.v * self.Ts))
            self.turn_steps = whole_steps(num, c(np.pi / 2.0) / (c(cfg.turn_rate) * self.Ts))
            self.v = c(cfg.side) / (c(self.side_steps) * self.Ts)
            self.turn_rate = c(np.pi / 2.0) / (c(self.turn_steps) * self.Ts)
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

    def velocities(self, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(vr, omegar) at step n >= 0 since RUN (int64 array), i.e. at t = n Ts."""
        num = self.num
        zero = num.c(0.0)
        t = n.astype(num.dtype) * self.Ts
        ones = np.ones_like(t)
        if self.kind == "circle":
            return self.v * ones, self.omega * ones
        if self.kind == "line":
            return self.v * ones, zero * ones
        if self.kind == "figure8":
            u = t / self.period
            frac = u - num.trunc_nonneg(u)
            return self.v * ones, self.omega0 * num.sin(self.two_pi * frac)
        if self.kind == "square":
            on_side = n % (self.side_steps + self.turn_steps) < self.side_steps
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
        thr = num.wrap_near(self.thetar + delta)
        self.xr = np.where(mask, xr, self.xr)
        self.yr = np.where(mask, yr, self.yr)
        self.thetar = np.where(mask, thr, self.thetar)
