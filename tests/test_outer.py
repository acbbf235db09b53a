"""The kinematic controller (design §5) against its Lyapunov proof (paper, Theorem 1)."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from wmrtrack.numerics import F32_MODE, F64_MODE
from wmrtrack.golden.outer import outer_gains, outer_loop

pos = st.floats(-50, 50)
ang = st.floats(-np.pi, np.pi)
gain = st.floats(0.1, 20)


@given(x=pos, y=pos, th=ang, xr=pos, yr=pos, thr=ang, vr=st.floats(-2, 2), wr=st.floats(-3, 3),
       kx=gain, ky=gain, kth=gain)
def test_lyapunov_derivative_is_nonpositive_with_ideal_velocity_tracking(x, y, th, xr, yr, thr, vr, wr, kx, ky, kth):
    num = F64_MODE
    g = outer_gains(num, kx, ky, kth)
    a = [num.arr([v]) for v in (x, y, th, xr, yr, thr, vr, wr)]
    o = outer_loop(num, g, *a)
    ex, ey, et, vK, wK = (float(v[0]) for v in (o.ex, o.ey, o.thetae, o.vK, o.omegaK))
    # error dynamics (paper eq. 12) with eta = etaK
    dex = wK * ey - vK + vr * np.cos(et)
    dey = -wK * ex + vr * np.sin(et)
    det = wr - wK
    # V1 = sqrt(1 + ex^2 + ey^2) - 1 + (2/ky) sin^2(et/2), differentiated by hand:
    root = np.sqrt(1 + ex * ex + ey * ey)
    dV1 = (ex * dex + ey * dey) / root + (2 / ky) * np.sin(et / 2) * np.cos(et / 2) * det
    closed_form = -kx * ex * ex / root - kth * np.sin(et) ** 2
    scale = 1 + abs(kx) * (ex * ex + ey * ey) + abs(ky * vr * ey) + abs(ky * kth) + abs(vK) * (abs(ex) + abs(ey))
    assert dV1 == pytest.approx(closed_form, abs=1e-12 * scale)
    assert dV1 <= 1e-12 * scale


@given(x=pos, y=pos, th=st.floats(-1000, 1000), xr=pos, yr=pos, thr=ang)
def test_robot_frame_error_is_a_rotation_of_the_global_error(x, y, th, xr, yr, thr):
    for num, tol in ((F64_MODE, 1e-12), (F32_MODE, 1e-5)):
        g = outer_gains(num, 1, 1, 1)
        th_w = num.wrap(num.arr([th]))
        o = outer_loop(num, g, num.arr([x]), num.arr([y]), th_w, num.arr([xr]), num.arr([yr]),
                       num.wrap(num.arr([thr])), num.arr([0.0]), num.arr([0.0]))
        n_global = np.hypot(float(o.xe[0]), float(o.ye[0]))
        n_robot = np.hypot(float(o.ex[0]), float(o.ey[0]))
        assert n_robot == pytest.approx(n_global, abs=tol * (1 + n_global))
        assert -np.pi - 1e-6 < float(o.thetae[0]) <= np.pi + 1e-6


def test_known_values_by_hand():
    """Robot at the origin heading +y, reference 1 m ahead of it on its +X axis... by hand:
    xe = 0, ye = 1 -> ex = sin(pi/2) * 1 = 1, ey = cos(pi/2) * 1 = 0; thetae = 0."""
    num = F64_MODE
    g = outer_gains(num, 2, 5, 2)
    o = outer_loop(num, g, *(num.arr([v]) for v in (0, 0, np.pi / 2, 0, 1, np.pi / 2, 0.4, 0.2)))
    assert float(o.ex[0]) == pytest.approx(1.0)
    assert float(o.ey[0]) == pytest.approx(0.0, abs=1e-15)
    assert float(o.vK[0]) == pytest.approx(0.4 + 2 * 1.0)   # vr cos 0 + kx ex
    assert float(o.omegaK[0]) == pytest.approx(0.2)         # omegar + 0 + 0
