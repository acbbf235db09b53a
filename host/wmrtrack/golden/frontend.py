"""Sensor front-end, pose estimate and PWM mapping of the firmware (design §8), golden
model: each raw frame (the fields of the C struct ``wmr_raw_t``) through encoders, gyro,
prediction, magnetometer, UWB fix and staleness, with the complementary filter or the EKF
and its start in phases, as firmware/core/wmr_frontend.c does. docs/sensors.md ("The
front-end step by step") has the order, the formulas and the reasons.
"""

from __future__ import annotations

import numpy as np

from ..config import EKF_HISTORY, ControllerConfig
from .. import numerics as nm
from ..numerics import Numerics, whole_steps

RAW_FIELDS = ("enc_L", "enc_R", "enc_fresh", "gyro_zout_h", "gyro_zout_l", "imu_fresh",
              "mag_xl", "mag_xh", "mag_yl", "mag_yh", "mag_fresh",
              "uwb_range_mm0", "uwb_range_mm1", "uwb_range_mm2", "uwb_age_ms", "uwb_fresh")

# sensor_flags bits (wmr.h WMR_SF_*)
SF_ENC_FRESH = 1 << 0
SF_IMU_FRESH = 1 << 1
SF_GYRO_SATURATED = 1 << 2
SF_GYRO_CALIBRATING = 1 << 3
SF_UWB_FRESH = 1 << 4
SF_UWB_USED = 1 << 5
SF_UWB_BAD_RANGE = 1 << 6
SF_UWB_INCONSISTENT = 1 << 7
SF_UWB_TOO_OLD = 1 << 8
SF_MAG_USED = 1 << 9
SF_UWB_OUTLIER = 1 << 10
SF_EST_STARTING = 1 << 11
SF_EST_RESTART = 1 << 12
SENSOR_FLAGS = {name[3:].lower(): value for name, value in list(globals().items()) if name.startswith("SF_")}

# the EKF's phases from its start (wmr.h wmr_est_phase_t)
LOCATE, HEADING, CONVERGING, TRACKING = 0, 1, 2, 3

AGE_LIMIT = 1 << 30   # ages saturate here (no overflow in long IDLE periods)
#: the covariance's upper triangle in the order it is stored (C: wmr_frontend_t.P)
P_ENTRIES = ("00", "01", "02", "03", "11", "12", "13", "22", "23", "33")
#: the pose's part of P (x, y, theta), as a run's record carries it (MCAP: /estimate's
#: pose.covariance): the column and the entry of P it is
POSE_COVARIANCE = {"cov_xx": "00", "cov_xy": "01", "cov_xtheta": "02", "cov_yy": "11", "cov_ytheta": "12",
                   "cov_thetatheta": "22"}


def wrap16(d: np.ndarray) -> np.ndarray:
    """A difference of 16-bit counters as the signed value in [-32768, 32767]."""
    d = d & 0xFFFF
    return np.where(d >= 32768, d - 65536, d)


def be16(hi: np.ndarray, lo: np.ndarray) -> np.ndarray:
    """int16 from a big-endian register pair."""
    return wrap16((hi.astype(np.int64) << 8) | lo.astype(np.int64))


def pwm_compare(duty: np.ndarray, n_counts: int) -> np.ndarray:
    """round(|duty| * n_counts), ties up, computed exactly from the float32 bits of |duty| <= 1.

    |duty| = m 2^e with the 24-bit significand m, so |duty| n_counts = m n_counts 2^e is an
    exact integer product scaled by a power of two; rounding it needs no float."""
    bits = np.abs(np.atleast_1d(duty).astype(np.float32)).view(np.uint32).astype(np.int64)
    exp = (bits >> 23) & 0xFF
    man = np.where(exp == 0, bits & 0x7FFFFF, (bits & 0x7FFFFF) | 0x800000)
    shift = 150 - np.maximum(exp, 1)                            # |duty| <= 1 -> shift >= 23
    prod = man * np.int64(n_counts)                             # < 2^24 * 2^16
    half = np.int64(1) << (np.minimum(shift, 62) - 1)
    return np.where(shift > 62, 0, (prod + half) >> np.minimum(shift, 62))


def pwm_outputs(duty: np.ndarray, arr: int, deadband, num: Numerics) -> tuple[np.ndarray, np.ndarray]:
    """(compare value, direction bit) of a duty in [-1, 1]: dead-band compensation
    |d| -> deadband + (1 - deadband) |d| for d != 0, then compare = round(|d| (arr + 1)),
    direction 1 for negative duty. Monotone, and |compare| <= arr + 1."""
    c = num.c
    one, zero = c(1.0), c(0.0)
    a = np.abs(duty)
    a = np.where(a > one, one, a)
    a = np.where(a > zero, deadband + (one - deadband) * a, zero)
    return pwm_compare(a, arr + 1).astype(np.uint32), (duty < zero).astype(np.int8)


def wheel_speed(num: Numerics, delta: np.ndarray, periods: np.ndarray, enc_scale, Ts) -> np.ndarray:
    """Wheel speed, rad/s, from a signed count delta over ``periods`` control periods:
    delta * (2 pi / CPR) / (periods * Ts), in this order."""
    return delta.astype(num.dtype) * enc_scale / (periods.astype(num.dtype) * Ts)


def gyro_rate(num: Numerics, raw: np.ndarray, bias, gyro_scale) -> np.ndarray:
    """Gyro rate, rad/s: (raw - bias) * (pi/180) / LSB."""
    return (raw.astype(num.dtype) - bias) * gyro_scale


class FrontEnd:
    """Sensor processing and pose estimate for N robots (state arrays of shape (N,))."""

    #: what ``process`` and ``reset`` write (Controller.copy_state_from copies them)
    STATE_ATTRS = ("used", "enc_init", "prev", "age", "v", "omega", "rate", "calib_sum", "calib_count", "bias",
                   "calibrated", "uwb_x", "uwb_y", "x", "y", "theta", "gbias", "P", "hist_dx", "hist_dy", "head",
                   "phase", "refused", "start_x", "start_y")

    def __init__(self, cfg: ControllerConfig, num: Numerics, n: int):
        f, c = cfg.frontend, num.c
        self.num, self.n, self.f = num, n, f
        self.Ts = c(cfg.Ts)
        self.enc_scale = c(2.0 * np.pi) / c(f.cpr)
        self.sign = {"L": np.int64(f.enc_sign_L), "R": np.int64(f.enc_sign_R)}
        self.half_r = c(0.5) * c(f.wheel_radius)
        self.r_over_2b = c(f.wheel_radius) / (c(2.0) * c(f.half_track))
        lsb = {250: nm.GYRO_LSB_250_F, 500: nm.GYRO_LSB_500_F, 1000: nm.GYRO_LSB_1000_F,
               2000: nm.GYRO_LSB_2000_F}[f.gyro_full_scale]
        self.gyro_scale = c(nm.DEG_TO_RAD_F) / c(lsb)
        self.calib_n = f.gyro_calib_samples
        self.mag_gain = c(f.mag_gain)
        self.mag_north = c(f.mag_north)
        self.uwb_gain = c(f.uwb_gain)
        self.milli = c(nm.MILLI_F)
        self.timeout = {name: whole_steps(num, c(getattr(f, name + "_timeout")) / self.Ts)
                        for name in ("enc", "imu", "mag", "uwb")}
        self.uwb_max_age = c(f.uwb_max_age)
        a = [(c(x), c(y)) for x, y in f.anchors]
        self.a = a
        self.pair = [(0, 1), (0, 2), (1, 2)]
        dist = [num.sqrt(num.arr((a[i][0] - a[j][0]) * (a[i][0] - a[j][0])
                                 + (a[i][1] - a[j][1]) * (a[i][1] - a[j][1])))[0] for i, j in self.pair]
        self.pair_max = [d + c(f.uwb_margin) for d in dist]
        self.range_max = max(dist) + c(f.uwb_margin)
        # linearised fix: A p = b, A = 2 [a1 - a0; a2 - a0], b_i = |a_i|^2 - |a0|^2 - r_i^2 + r0^2
        two = c(2.0)
        a11, a12 = two * (a[1][0] - a[0][0]), two * (a[1][1] - a[0][1])
        a21, a22 = two * (a[2][0] - a[0][0]), two * (a[2][1] - a[0][1])
        det = a11 * a22 - a12 * a21
        self.inv = (a22 / det, -a12 / det, -a21 / det, a11 / det)
        n0 = a[0][0] * a[0][0] + a[0][1] * a[0][1]
        self.kb = (a[1][0] * a[1][0] + a[1][1] * a[1][1] - n0, a[2][0] * a[2][0] + a[2][1] * a[2][1] - n0)
        self.consistency = c(f.uwb_consistency)
        self.odometry = bool(f.odometry)
        self.ekf = f.estimator == "ekf"
        sq = lambda v: c(v) * c(v)  # noqa: E731
        self.q_speed = sq(self.Ts * c(f.ekf_speed_sd))
        self.q_gyro = sq(self.Ts * c(f.ekf_gyro_sd))
        self.q_bias = sq(f.ekf_bias_walk) * self.Ts
        self.r_uwb = sq(f.ekf_uwb_sd)
        self.gate = c(f.ekf_gate)
        self.P0 = {"00": sq(f.ekf_pos0_sd), "11": sq(f.ekf_pos0_sd), "22": sq(f.ekf_theta0_sd),
                   "33": sq(f.ekf_bias0_sd)}
        self.start_phase = LOCATE if self.ekf and f.ekf_start == "uwb" else TRACKING
        self.baseline_sq = sq(f.ekf_heading_baseline)
        self.ready_p22 = sq(f.ekf_ready_theta_sd)
        self.two_r_uwb = c(2.0) * self.r_uwb
        self.reinit_after = int(f.ekf_reinit_after)
        self.mag_p22 = sq(f.ekf_mag_sd)
        self.reset()

    def reset(self) -> None:
        num, n, z = self.num, self.n, np.zeros(self.n, self.num.dtype)
        i = lambda v=0: np.full(n, v, np.int64)  # noqa: E731
        self.used = np.zeros(n, bool)            # a raw frame has been processed since reset
        self.enc_init = np.zeros(n, bool)
        self.prev = {"L": i(), "R": i()}
        self.age = {"enc": i(), "imu": i(), "mag": i(), "uwb": i()}
        self.v, self.omega, self.rate = z.copy(), z.copy(), z.copy()
        self.calib_sum, self.calib_count = i(), i()
        self.bias = z.copy()
        self.calibrated = np.zeros(n, bool)
        self.uwb_x, self.uwb_y = z.copy(), z.copy()
        self.x = num.arr(np.full(n, self.f.x0))
        self.y = num.arr(np.full(n, self.f.y0))
        self.theta = num.wrap(num.arr(np.full(n, self.f.theta0)))
        self.gbias = z.copy()
        self.P = {e: np.full(n, self.P0.get(e, num.c(0.0)), num.dtype) for e in P_ENTRIES}
        self.hist_dx = np.zeros((EKF_HISTORY, n), num.dtype)
        self.hist_dy = np.zeros((EKF_HISTORY, n), num.dtype)
        self.head = i()
        self.phase = i(self.start_phase)
        self.refused = i()
        self.start_x, self.start_y = z.copy(), z.copy()

    def uwb_fix(self, ranges_mm) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, ranges physical, fix consistent) from the three ranges in mm."""
        num, zero = self.num, self.num.c(0.0)
        r = [np.asarray(mm).astype(num.dtype) * self.milli for mm in ranges_mm]
        range_ok = np.ones(np.shape(r[0]), bool)
        for ri in r:
            range_ok &= (ri >= zero) & (ri <= self.range_max)
        for (i, j), limit in zip(self.pair, self.pair_max):
            range_ok &= np.abs(r[i] - r[j]) <= limit
        r0sq = r[0] * r[0]
        b1 = self.kb[0] - r[1] * r[1] + r0sq
        b2 = self.kb[1] - r[2] * r[2] + r0sq
        ux = self.inv[0] * b1 + self.inv[1] * b2
        uy = self.inv[2] * b1 + self.inv[3] * b2
        dx, dy = ux - self.a[0][0], uy - self.a[0][1]
        residual = np.abs(num.sqrt(dx * dx + dy * dy) - r[0])
        return ux, uy, range_ok, residual <= self.consistency

    def ekf_predict(self, live: np.ndarray) -> None:
        """Step 3 of the EKF (module docstring) where ``live``; the ring advances always."""
        num, Ts, P = self.num, self.Ts, self.P
        turn = Ts * (self.rate - self.gbias)
        s, co = num.sincos(self.theta + num.c(0.5) * turn)      # the period's mean heading
        dx = np.where(live, Ts * (self.v * co), num.c(0.0))
        dy = np.where(live, Ts * (self.v * s), num.c(0.0))
        self.x = np.where(live, self.x + dx, self.x)
        self.y = np.where(live, self.y + dy, self.y)
        self.theta = np.where(live, num.wrap_near(self.theta + turn), self.theta)
        jx = -(Ts * (self.v * s))          # d x / d theta
        jy = Ts * (self.v * co)            # d y / d theta
        # A = F P (the rows needed for the upper triangle of A F^T)
        a00 = P["00"] + jx * P["02"]
        a01 = P["01"] + jx * P["12"]
        a02 = P["02"] + jx * P["22"]
        a03 = P["03"] + jx * P["23"]
        a11 = P["11"] + jy * P["12"]
        a12 = P["12"] + jy * P["22"]
        a13 = P["13"] + jy * P["23"]
        a22 = P["22"] - Ts * P["23"]
        a23 = P["23"] - Ts * P["33"]
        a33 = P["33"]
        new = {"00": (a00 + jx * a02) + self.q_speed * (co * co),
               "01": (a01 + jy * a02) + self.q_speed * (co * s),
               "02": a02 - Ts * a03,
               "03": a03,
               "11": (a11 + jy * a12) + self.q_speed * (s * s),
               "12": a12 - Ts * a13,
               "13": a13,
               "22": (a22 - Ts * a23) + self.q_gyro,
               "23": a23,
               "33": a33 + self.q_bias}
        for e in P_ENTRIES:
            P[e] = np.where(live, new[e], P[e])
        rows = np.arange(self.n)
        self.hist_dx[self.head, rows] = dx
        self.hist_dy[self.head, rows] = dy
        self.head = (self.head + 1) % EKF_HISTORY

    def ekf_back(self, age_ms) -> tuple[np.ndarray, np.ndarray]:
        """The displacement since a fix measured ``age_ms`` ago: the sum of the newest
        round(age / Ts) periods' displacements (the estimate then was p minus it)."""
        num, c = self.num, self.num.c
        delay = num.trunc_nonneg(age_ms.astype(num.dtype) * self.milli / self.Ts + c(0.5)).astype(np.int64)
        delay = np.minimum(delay, EKF_HISTORY - 1)
        sx = np.zeros(self.n, num.dtype)
        sy = np.zeros(self.n, num.dtype)
        rows = np.arange(self.n)
        for i in range(1, EKF_HISTORY):
            slot = (self.head - i) % EKF_HISTORY
            back = i <= delay
            sx = np.where(back, sx + self.hist_dx[slot, rows], sx)
            sy = np.where(back, sy + self.hist_dy[slot, rows], sy)
        return sx, sy

    def ekf_correct(self, valid: np.ndarray, ux, uy, sx, sy, gated: np.ndarray) -> np.ndarray:
        """Step 5 of the EKF with the fixes that passed the checks, (sx, sy) their
        ekf_back; the gate applies where ``gated`` (elsewhere any finite distance is
        taken). Returns the fixes used."""
        num, c, P = self.num, self.num.c, self.P
        nu0 = ux - (self.x - sx)
        nu1 = uy - (self.y - sy)
        s00 = P["00"] + self.r_uwb
        s11 = P["11"] + self.r_uwb
        s01 = P["01"]
        inv_det = c(1.0) / (s00 * s11 - s01 * s01)
        # S^-1 = [s11 -s01; -s01 s00] / det
        i00, i01, i11 = s11 * inv_det, -(s01 * inv_det), s00 * inv_det
        d2 = (nu0 * (i00 * nu0 + i01 * nu1)) + (nu1 * (i01 * nu0 + i11 * nu1))
        # (both also refuse a NaN distance)
        accept = valid & np.where(gated, d2 <= self.gate, np.isfinite(d2))
        # K = P[:, 0:2] S^-1, row by row: (P_i0, P_i1) of x, y, theta, b
        cols = ((P["00"], P["01"]), (P["01"], P["11"]), (P["02"], P["12"]), (P["03"], P["13"]))
        K = [(p0 * i00 + p1 * i01, p0 * i01 + p1 * i11) for p0, p1 in cols]
        new_state = [st + (k0 * nu0 + k1 * nu1) for st, (k0, k1) in zip((self.x, self.y, self.theta, self.gbias), K)]
        self.x = np.where(accept, new_state[0], self.x)
        self.y = np.where(accept, new_state[1], self.y)
        self.theta = np.where(accept, num.wrap_near(new_state[2]), self.theta)
        self.gbias = np.where(accept, new_state[3], self.gbias)
        # P -= K P[0:2, :], upper triangle: P_ij -= K_i0 P_0j + K_i1 P_1j
        row0 = {"0": P["00"], "1": P["01"], "2": P["02"], "3": P["03"]}
        row1 = {"0": P["01"], "1": P["11"], "2": P["12"], "3": P["13"]}
        new = {e: P[e] - (K[int(e[0])][0] * row0[e[1]] + K[int(e[0])][1] * row1[e[1]]) for e in P_ENTRIES}
        for e in P_ENTRIES:
            P[e] = np.where(accept, new[e], P[e])
        return accept

    def ekf_locate(self, where: np.ndarray, ux, uy, sx, sy) -> None:
        """The start's first step, where ``where``: the position from the fix (placed now by
        the displacement since it), the covariance that of the fix alone (the bias's
        variance kept), the fix kept as the heading's starting point."""
        P, zero = self.P, self.num.c(0.0)
        self.x = np.where(where, ux + sx, self.x)
        self.y = np.where(where, uy + sy, self.y)
        self.start_x = np.where(where, ux, self.start_x)
        self.start_y = np.where(where, uy, self.start_y)
        for e in P_ENTRIES:
            if e != "33":
                P[e] = np.where(where, self.r_uwb if e in ("00", "11") else zero, P[e])
        self.phase = np.where(where, HEADING, self.phase)
        self.refused = np.where(where, 0, self.refused)

    def ekf_turn(self, where: np.ndarray, d) -> tuple[np.ndarray, np.ndarray]:
        """The heading turned by ``d`` where ``where``, and the ring of displacements with
        it; returns sin d and cos d (the callers turn the position their own way)."""
        num = self.num
        s, co = num.sincos(d)
        self.theta = np.where(where, num.wrap_near(self.theta + d), self.theta)
        hx, hy = self.hist_dx, self.hist_dy
        self.hist_dx = np.where(where, co * hx - s * hy, hx)
        self.hist_dy = np.where(where, s * hx + co * hy, hy)
        return s, co

    def ekf_heading(self, where: np.ndarray, ux, uy, sx, sy) -> None:
        """The start's second step, where ``where`` and once the estimate has moved
        ekf_heading_baseline from the first fix: the odometry's displacement o (in the
        estimate's frame, at the fixes' times) against the UWB's w gives the heading's
        error, d = atan2(o x w, o . w); the estimate, its displacements since the fix
        and the ring turn by d about the first fix, the position is the fix's, and the
        heading's variance that of the direction of w: 2 r_uwb / |o|^2."""
        num, P, zero = self.num, self.P, self.num.c(0.0)
        ox = (self.x - sx) - self.start_x
        oy = (self.y - sy) - self.start_y
        wx = ux - self.start_x
        wy = uy - self.start_y
        o2 = ox * ox + oy * oy
        turn = where & (o2 >= self.baseline_sq)
        s, co = self.ekf_turn(turn, num.atan2(ox * wy - oy * wx, ox * wx + oy * wy))
        self.x = np.where(turn, ux + (co * sx - s * sy), self.x)
        self.y = np.where(turn, uy + (s * sx + co * sy), self.y)
        for e in P_ENTRIES:
            if e != "33":
                value = self.r_uwb if e in ("00", "11") else (self.two_r_uwb / o2 if e == "22" else zero)
                P[e] = np.where(turn, value, P[e])
        self.phase = np.where(turn, CONVERGING, self.phase)

    def ekf_compass(self, where: np.ndarray, heading) -> None:
        """The start's heading from the compass (mag_gain > 0), where ``where`` (HEADING):
        the estimate, its ring and its displacement since the first fix turn by
        d = wrap(heading - theta) about that fix; the heading's variance ekf_mag_sd^2, the
        position's kept, the cross terms 0; CONVERGING."""
        num, P, zero = self.num, self.P, self.num.c(0.0)
        s, co = self.ekf_turn(where, num.wrap_near(heading - self.theta))
        rx, ry = self.x - self.start_x, self.y - self.start_y
        self.x = np.where(where, self.start_x + (co * rx - s * ry), self.x)
        self.y = np.where(where, self.start_y + (s * rx + co * ry), self.y)
        for e in ("01", "02", "03", "12", "13", "23"):
            P[e] = np.where(where, zero, P[e])
        P["22"] = np.where(where, self.mag_p22, P["22"])
        self.phase = np.where(where, CONVERGING, self.phase)

    def ekf_update(self, valid: np.ndarray, ux, uy, age_ms) -> tuple[np.ndarray, np.ndarray]:
        """Step 5 of the EKF by its phase (module docstring): (fixes used, restarts)."""
        sx, sy = self.ekf_back(age_ms)
        phase = self.phase
        locate = valid & (phase == LOCATE)
        heading = valid & (phase == HEADING)
        self.ekf_heading(heading, ux, uy, sx, sy)
        filtering = valid & (phase >= CONVERGING)
        accept = self.ekf_correct(filtering, ux, uy, sx, sy, phase == TRACKING)
        refused = filtering & (phase == TRACKING) & ~accept
        self.refused = np.where(refused, np.minimum(self.refused + 1, AGE_LIMIT),
                                np.where(accept & (phase == TRACKING), 0, self.refused))
        restart = refused & (self.reinit_after > 0) & (self.refused >= self.reinit_after)
        self.ekf_locate(locate | restart, ux, uy, sx, sy)
        self.phase = np.where((self.phase == CONVERGING) & (self.P["22"] <= self.ready_p22), TRACKING, self.phase)
        return accept | locate | heading | restart, restart

    def ready(self) -> np.ndarray:
        """RUN may start: no raw frame seen (measured-state use), or the gyro is calibrated
        and (estimator ekf) the start has a position."""
        return ~self.used | (self.calibrated & (self.phase != LOCATE))

    def process(self, raw: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """One raw frame for every robot -> (measured state, sensor outputs incl. stale flags).
        The blocks in order; firmware/core/wmr_frontend.c's wmr_frontend_process has the same."""
        g = {k: np.asarray(raw[k]).astype(np.int64) for k in RAW_FIELDS}
        self.used[:] = True
        flags = self.encoders(g)
        flags |= self.gyro(g)
        self.predict()
        flags |= self.magnetometer(g)
        flags |= self.uwb(g)

        # 6. staleness, and the estimate
        stale = {name: self.age[name] > self.timeout[name] for name in ("enc", "imu", "uwb")}
        stale["mag"] = (self.age["mag"] > self.timeout["mag"]) & (self.mag_gain > self.num.c(0.0))
        meas = {"x": self.x.copy(), "y": self.y.copy(), "theta": self.theta.copy(),
                "v": self.v.copy(), "omega": self.omega.copy()}
        rate_out = self.rate - self.gbias if self.ekf else self.rate
        sensors = {"gyro_rate": rate_out.copy(), "uwb_x": self.uwb_x.copy(), "uwb_y": self.uwb_y.copy(),
                   "sensor_flags": flags.astype(np.uint32), "stale": stale}
        return meas, sensors

    def encoders(self, g: dict[str, np.ndarray]) -> np.ndarray:
        """1. The wheel speeds from the counters' change over the periods since the last
        fresh sample (0 on the first). Returns the sensor flags."""
        num, zero = self.num, self.num.c(0.0)
        fresh = g["enc_fresh"] != 0
        first = fresh & ~self.enc_init
        steady = fresh & self.enc_init
        w = {}
        for side in ("L", "R"):
            cnt = g["enc_" + side] & 0xFFFF
            d = wrap16(cnt - self.prev[side]) * self.sign[side]
            w[side] = wheel_speed(num, d, self.age["enc"] + 1, self.enc_scale, self.Ts)
            self.prev[side] = np.where(fresh, cnt, self.prev[side])
        v = (w["R"] + w["L"]) * self.half_r
        om = (w["R"] - w["L"]) * self.r_over_2b
        self.v = np.where(steady, v, np.where(first, zero, self.v))
        self.omega = np.where(steady, om, np.where(first, zero, self.omega))
        self.enc_init |= fresh
        self.age["enc"] = np.where(fresh, 0, np.minimum(self.age["enc"] + 1, AGE_LIMIT))
        return np.where(fresh, SF_ENC_FRESH, 0)

    def gyro(self, g: dict[str, np.ndarray]) -> np.ndarray:
        """2. The bias calibration's sum until it has its samples, then the rate."""
        num = self.num
        imu = g["imu_fresh"] != 0
        raw_z = be16(g["gyro_zout_h"], g["gyro_zout_l"])
        flags = np.where(imu, SF_IMU_FRESH, 0)
        flags |= np.where(imu & ((raw_z == 32767) | (raw_z == -32768)), SF_GYRO_SATURATED, 0)
        calibrating = imu & ~self.calibrated
        self.calib_sum = np.where(calibrating, self.calib_sum + raw_z, self.calib_sum)
        self.calib_count = np.where(calibrating, self.calib_count + 1, self.calib_count)
        done = calibrating & (self.calib_count >= self.calib_n)
        self.bias = np.where(done, self.calib_sum.astype(num.dtype) / self.calib_count.astype(num.dtype), self.bias)
        rate = gyro_rate(num, raw_z, self.bias, self.gyro_scale)
        self.rate = np.where(imu & self.calibrated, rate, self.rate)
        self.calibrated |= done
        flags |= np.where(~self.calibrated, SF_GYRO_CALIBRATING, 0)
        self.age["imu"] = np.where(imu, 0, np.minimum(self.age["imu"] + 1, AGE_LIMIT))
        return flags

    def predict(self) -> None:
        """3. The EKF's prediction, or odometry (if on) and the gyro's heading, once calibrated."""
        num, live = self.num, self.calibrated
        if self.ekf:
            self.ekf_predict(live)
            return
        if self.odometry:
            s, co = num.sincos(self.theta)
            self.x = np.where(live, self.x + self.Ts * (self.v * co), self.x)
            self.y = np.where(live, self.y + self.Ts * (self.v * s), self.y)
        self.theta = np.where(live, num.wrap_near(self.theta + self.Ts * self.rate), self.theta)

    def magnetometer(self, g: dict[str, np.ndarray]) -> np.ndarray:
        """4. The heading pulled toward the compass's by mag_gain (0: unused)."""
        num, zero = self.num, self.num.c(0.0)
        mag = g["mag_fresh"] != 0
        flags = np.zeros(self.n, np.int64)
        if self.mag_gain > zero:
            mx = wrap16((g["mag_xh"] << 8) | g["mag_xl"]).astype(num.dtype)
            my = wrap16((g["mag_yh"] << 8) | g["mag_yl"]).astype(num.dtype)
            use = mag & ((mx != zero) | (my != zero))
            heading = num.wrap(self.mag_north - num.atan2(my, mx))
            if self.ekf:
                self.ekf_compass(use & (self.phase == HEADING), heading)
            theta = num.wrap_near(self.theta + self.mag_gain * num.wrap_near(heading - self.theta))
            self.theta = np.where(use, theta, self.theta)
            flags = np.where(use, SF_MAG_USED, 0)
        self.age["mag"] = np.where(mag, 0, np.minimum(self.age["mag"] + 1, AGE_LIMIT))
        return flags

    def uwb(self, g: dict[str, np.ndarray]) -> np.ndarray:
        """5. A fix that passes the checks corrects the EKF (its gate may still refuse it) or
        is blended in with uwb_gain. Returns the sensor flags."""
        num = self.num
        uwb = g["uwb_fresh"] != 0
        flags = np.where(uwb, SF_UWB_FRESH, 0)
        ux, uy, range_ok, consistent = self.uwb_fix([g[f"uwb_range_mm{i}"] for i in range(3)])
        age_ok = g["uwb_age_ms"].astype(num.dtype) * self.milli <= self.uwb_max_age
        valid = uwb & range_ok & age_ok & consistent
        flags |= np.where(uwb & ~range_ok, SF_UWB_BAD_RANGE, 0)
        flags |= np.where(uwb & range_ok & ~age_ok, SF_UWB_TOO_OLD, 0)
        flags |= np.where(uwb & range_ok & age_ok & ~consistent, SF_UWB_INCONSISTENT, 0)
        if self.ekf:
            accept, restart = self.ekf_update(valid, ux, uy, g["uwb_age_ms"])
            flags |= np.where(valid & ~accept | restart, SF_UWB_OUTLIER, 0)
            flags |= np.where(restart, SF_EST_RESTART, 0)
            flags |= np.where(self.phase != TRACKING, SF_EST_STARTING, 0)
        else:
            accept = valid
            if self.uwb_gain == num.c(1.0):
                nx, ny = ux, uy
            else:
                nx = self.x + self.uwb_gain * (ux - self.x)
                ny = self.y + self.uwb_gain * (uy - self.y)
            self.x = np.where(accept, nx, self.x)
            self.y = np.where(accept, ny, self.y)
        flags |= np.where(accept, SF_UWB_USED, 0)
        self.uwb_x = np.where(accept, ux, self.uwb_x)
        self.uwb_y = np.where(accept, uy, self.uwb_y)
        self.age["uwb"] = np.where(accept, 0, np.minimum(self.age["uwb"] + 1, AGE_LIMIT))
        return flags
