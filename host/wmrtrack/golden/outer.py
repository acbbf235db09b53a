"""Outer loop: pose error and the kinematic controller (design §5, paper eqs. 10, 11, 13).

::

    xe = xr - x,  ye = yr - y,  thetae = wrap(thetar - theta)
    ex =  cos(theta) xe + sin(theta) ye
    ey = -sin(theta) xe + cos(theta) ye
    vK     = vr cos(thetae) + kx ex
    omegaK = omegar + ky vr ey / sqrt(1 + ex^2 + ey^2) + ky ktheta sin(thetae)

``theta`` is the already wrapped measured heading. Units: m, rad, m/s, rad/s.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .numerics import Numerics


class OuterGains(NamedTuple):
    kx: np.floating
    ky: np.floating
    ky_ktheta: np.floating  # ky * ktheta, formed once in the mode's arithmetic


class OuterResult(NamedTuple):
    xe: np.ndarray
    ye: np.ndarray
    thetae: np.ndarray
    ex: np.ndarray
    ey: np.ndarray
    vK: np.ndarray
    omegaK: np.ndarray


def outer_gains(num: Numerics, kx: float, ky: float, ktheta: float) -> OuterGains:
    return OuterGains(num.c(kx), num.c(ky), num.c(ky) * num.c(ktheta))


def outer_loop(num: Numerics, g: OuterGains, x, y, theta, xr, yr, thetar, vr, omegar) -> OuterResult:
    xe = xr - x
    ye = yr - y
    thetae = num.wrap_near(thetar - theta)
    s, c = num.sincos(theta)
    ex = c * xe + s * ye
    ey = -s * xe + c * ye
    se, ce = num.sincos(thetae)
    vK = vr * ce + g.kx * ex
    omegaK = omegar + g.ky * vr * ey / num.sqrt(num.c(1.0) + ex * ex + ey * ey) + g.ky_ktheta * se
    return OuterResult(xe, ye, thetae, ex, ey, vK, omegaK)

