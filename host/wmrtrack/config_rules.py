"""The configuration rules params.toml names but its language cannot say, each the
Python twin of firmware/core/wmr_rules.c's wmr_rule_<name>. ``c`` is the dtype the
rules are evaluated in (float32: the C core's arithmetic); each returns whether the rule
holds. Unlike the C core, which stops at the first broken rule, config.py lists every
broken one, so each guards against what earlier rules already refused."""

from __future__ import annotations

import numpy as np

from .numerics import numerics, whole_steps

#: periods of odometry displacement the EKF keeps to place a delayed fix (C: WMR_EKF_HISTORY)
EKF_HISTORY = 32


def _num(c):
    return numerics("f32" if c == np.float32 else "f64")


def _positive(c, x) -> bool:
    return bool(c(x) > c(0)) and bool(np.isfinite(c(x)))


def boundary_layer(cfg, c, ch: str) -> bool:
    """(k2 + k1 / sigma^(1 - rho) + k3 / phi) Ts < 2: in the layer the error feeds back
    through k2 s, k1 fal(e) (slope 1/sigma^(1-rho) inside |e| <= sigma) and k3 s / phi,
    and forward Euler of de/dt = -G e is stable only for G Ts < 2."""
    g = getattr(cfg, ch)
    if not (bool(c(0) < c(g.rho) < c(1)) and _positive(c, g.sigma)):
        return True                     # refused by rho's or sigma's own rule
    fal_den = _num(c).pow(np.array([c(g.sigma)], c), c(1) - c(g.rho))[0]
    gt = (c(g.k2) + c(g.k1) / fal_den + c(g.k3) / c(g.phi)) * c(cfg.Ts)   # a tiny phi: inf, refused
    return bool(gt < c(2))


def anchors_span(cfg, c) -> bool:
    """Three anchors within +-1000 m (the positions' range) whose doubled triangle area
    |det| is at least 0.01 m^2."""
    anchors = cfg.frontend.anchors
    if len(anchors) != 3:
        return False
    a = [(c(x), c(y)) for x, y in anchors]
    if not all(c(-1000) <= x <= c(1000) and c(-1000) <= y <= c(1000) for x, y in a):
        return False
    det = (a[1][0] - a[0][0]) * (a[2][1] - a[0][1]) - (a[1][1] - a[0][1]) * (a[2][0] - a[0][0])
    return bool(np.abs(det) >= c(0.01))


def ekf_history(cfg, c) -> bool:
    """The oldest fix accepted, uwb_max_age ago, within the EKF's EKF_HISTORY - 1 periods."""
    return whole_steps(_num(c), c(cfg.frontend.uwb_max_age) / c(cfg.Ts)) <= EKF_HISTORY - 1
