"""Outer loop: pose error and the kinematic controller (design §5, paper eqs. 10, 11, 13).

::

    xe = xr - x,  ye = yr - y,  thetae = wrap(thetar - theta)
    ex =  cos(theta) xe + sin(theta) ye
    ey = -sin(theta) xe + cos(theta) ye
    vK     = vr cos(thetae) + kx ex
    omegaK = omegar + ky vr ey / sqrt(1 + ex^2 + ey^2) + ky ktheta sin(thetae)

``theta`` is the already wrapped measured heading. Units: m, rad, m/s, rad/s.

Held (an estimate still starting, golden/frontend.py): vK = vr and omegaK = omegar, the
reference's own velocities, which the inner loops track on the encoders while the pose
is not known well enough to close the loop on it. The errors are computed as ever, so
the divergence bound on |(xe, ye)| (the position is UWB's from the start's first fix)
still stops a robot that drives away while it holds.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..numerics import Numerics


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



def held_outer(num: Numerics, o: OuterResult, held: np.ndarray, vr, omegar) -> OuterResult:
    """``o`` where not ``held``; where it is, the commands are the reference's velocities
    (module docstring), the errors ``o``'s."""
    return o._replace(vK=np.where(held, vr, o.vK).astype(num.dtype),
                      omegaK=np.where(held, omegar, o.omegaK).astype(num.dtype))
