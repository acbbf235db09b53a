"""The configuration rules params.toml names but its language cannot say, each the
Python twin of firmware/core/wmr_rules.c's wmr_rule_<name>. ``dtype`` is the type
the rules are evaluated in (float32: the C core's arithmetic); each returns whether the rule
holds. Unlike the C core, which stops at the first broken rule, config.py lists every
broken one, so each guards against what earlier rules already refused."""

from __future__ import annotations

import numpy as np

from .numerics import numerics, whole_steps

#: periods of odometry displacement the EKF keeps to place a delayed fix (C: WMR_EKF_HISTORY)
EKF_HISTORY = 32


def _num(dtype):
    return numerics("f32" if dtype == np.float32 else "f64")


def _positive(dtype, x) -> bool:
    return bool(dtype(x) > dtype(0)) and bool(np.isfinite(dtype(x)))


def boundary_layer(cfg, dtype, ch: str) -> bool:
    """(k2 + k1 / sigma^(1 - rho) + k3 / phi) Ts < 2: in the layer the error feeds back
    through k2 s, k1 fal(e) (slope 1/sigma^(1-rho) inside |e| <= sigma) and k3 s / phi,
    and forward Euler of de/dt = -G e is stable only for G Ts < 2."""
    g = getattr(cfg, ch)
    if not (bool(dtype(0) < dtype(g.rho) < dtype(1)) and _positive(dtype, g.sigma)):
        return True                     # refused by rho's or sigma's own rule
    fal_den = _num(dtype).pow(np.array([dtype(g.sigma)], dtype), dtype(1) - dtype(g.rho))[0]
    gt = (dtype(g.k2) + dtype(g.k1) / fal_den + dtype(g.k3) / dtype(g.phi)) * dtype(cfg.Ts)   # a tiny phi: inf, refused
    return bool(gt < dtype(2))


def anchors_span(cfg, dtype) -> bool:
    """Three anchors within +-1000 m (the positions' range) whose doubled triangle area
    |det| is at least 0.01 m^2."""
    anchors = cfg.frontend.anchors
    if len(anchors) != 3:
        return False
    a = [(dtype(x), dtype(y)) for x, y in anchors]
    if not all(dtype(-1000) <= x <= dtype(1000) and dtype(-1000) <= y <= dtype(1000) for x, y in a):
        return False
    det = (a[1][0] - a[0][0]) * (a[2][1] - a[0][1]) - (a[1][1] - a[0][1]) * (a[2][0] - a[0][0])
    return bool(np.abs(det) >= dtype(0.01))


def ekf_history(cfg, dtype) -> bool:
    """The oldest fix accepted, uwb_max_age ago, within the EKF's EKF_HISTORY - 1 periods."""
    return whole_steps(_num(dtype), dtype(cfg.frontend.uwb_max_age) / dtype(cfg.Ts)) <= EKF_HISTORY - 1
