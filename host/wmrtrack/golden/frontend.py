"""Sensor front-end, pose estimate and PWM mapping of the firmware (SPEC §8), golden model.

A raw frame carries what the firmware reads from its hardware in one control period
(field names as in the C struct ``wmr_raw_t``)::

    enc_L, enc_R          uint16  encoder timer counters (TIMx_CNT)
    enc_fresh             uint8   1: the counters were read this period
    gyro_zout_h, _l       uint8   MPU-9150 registers 0x47, 0x48 (big-endian int16)
    imu_fresh             uint8   1: a new gyro sample
    mag_xl, mag_xh, mag_yl, mag_yh   uint8  magnetometer HXL..HYH (little-endian int16)
    mag_fresh             uint8
    uwb_range_mm0..2      int32   ranges to the three anchors, mm (negative = module error)
    uwb_age_ms            uint16  age of those ranges when the frame was sent
    uwb_fresh             uint8   1: new ranges this period

Processing per frame, in this order (the C core's wmr_frontend.c does the same):

1. encoders: delta = counter difference as a signed 16-bit value (exact across
   wrap-around for |delta| < 32768), wheel speed = sign * delta * (2 pi / CPR) / (n Ts)
   with n the periods since the last fresh sample; v = r (wR + wL) / 2,
   omega = r (wR - wL) / (2 b). The first frame after reset only latches the counters.
2. gyro: raw = int16 from the two bytes; |raw| at full scale (32767 or -32768) is
   flagged as saturated. The first ``gyro_calib_samples`` fresh samples are averaged
   into the bias (standing still); then rate = (raw - bias) * (pi/180) / LSB.
3. prediction (once calibrated): with odometry, x += Ts v cos(theta), y += Ts v
   sin(theta) with the previous heading; theta = wrap(theta + Ts rate).
4. magnetometer (mag_gain > 0, fresh, field not zero): heading
   wrap(mag_north - atan2(my, mx)); theta = wrap(theta + mag_gain wrap(heading - theta)).
5. UWB (fresh): ranges r_i = mm * 0.001 must lie in [0, diagonal + margin], differ
   pairwise by at most the anchor distance + margin, and be at most ``uwb_max_age``
   old; the fix solves the two range-difference equations (exact for three anchors),
   and is used only when its residual |(|p - a0|) - r0| <= ``uwb_consistency``.
   Then x = x + gain (ux - x) (x = ux exactly when gain = 1, the paper's raw UWB).
6. staleness: periods since the last fresh encoder, IMU, magnetometer sample and the
   last *accepted* UWB fix, against each timeout (rounded to whole periods).

The measured state handed to the loops is (x, y, theta) of the estimate, v and omega
from the encoders, as in the paper.
"""

from __future__ import annotations

import numpy as np

from ..config import ControllerConfig
from . import numerics as nm
from .numerics import Numerics, whole_steps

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
SENSOR_FLAGS = {name[3:].lower(): value for name, value in list(globals().items()) if name.startswith("SF_")}

AGE_LIMIT = 1 << 30   # ages saturate here (no overflow in long IDLE periods)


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
                   "calibrated", "uwb_x", "uwb_y", "x", "y", "theta")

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

    def ready(self) -> np.ndarray:
        """RUN may start: no raw frame seen (measured-state use), or the gyro is calibrated."""
        return ~self.used | self.calibrated

    def process(self, raw: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """One raw frame for every robot -> (measured state, sensor outputs incl. stale flags)."""
        num, c = self.num, self.num.c
        zero = c(0.0)
        g = {k: np.asarray(raw[k]).astype(np.int64) for k in RAW_FIELDS}
        flags = np.zeros(self.n, np.int64)
        self.used[:] = True

        # 1. encoders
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
        flags |= np.where(fresh, SF_ENC_FRESH, 0)

        # 2. gyro
        imu = g["imu_fresh"] != 0
        raw_z = be16(g["gyro_zout_h"], g["gyro_zout_l"])
        flags |= np.where(imu, SF_IMU_FRESH, 0)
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

        # 3. prediction
        live = self.calibrated
        if self.odometry:
            s, co = num.sincos(self.theta)
            self.x = np.where(live, self.x + self.Ts * (self.v * co), self.x)
            self.y = np.where(live, self.y + self.Ts * (self.v * s), self.y)
        self.theta = np.where(live, num.wrap_near(self.theta + self.Ts * self.rate), self.theta)

        # 4. magnetometer
        mag = g["mag_fresh"] != 0
        if self.mag_gain > zero:
            mx = wrap16((g["mag_xh"] << 8) | g["mag_xl"]).astype(num.dtype)
            my = wrap16((g["mag_yh"] << 8) | g["mag_yl"]).astype(num.dtype)
            use = mag & ((mx != zero) | (my != zero))
            heading = num.wrap(self.mag_north - num.atan2(my, mx))
            theta = num.wrap_near(self.theta + self.mag_gain * num.wrap_near(heading - self.theta))
            self.theta = np.where(use, theta, self.theta)
            flags |= np.where(use, SF_MAG_USED, 0)
        self.age["mag"] = np.where(mag, 0, np.minimum(self.age["mag"] + 1, AGE_LIMIT))

        # 5. UWB
        uwb = g["uwb_fresh"] != 0
        flags |= np.where(uwb, SF_UWB_FRESH, 0)
        ux, uy, range_ok, consistent = self.uwb_fix([g[f"uwb_range_mm{i}"] for i in range(3)])
        age_ok = g["uwb_age_ms"].astype(num.dtype) * self.milli <= self.uwb_max_age
        accept = uwb & range_ok & age_ok & consistent
        flags |= np.where(uwb & ~range_ok, SF_UWB_BAD_RANGE, 0)
        flags |= np.where(uwb & range_ok & ~age_ok, SF_UWB_TOO_OLD, 0)
        flags |= np.where(uwb & range_ok & age_ok & ~consistent, SF_UWB_INCONSISTENT, 0)
        flags |= np.where(accept, SF_UWB_USED, 0)
        self.uwb_x = np.where(accept, ux, self.uwb_x)
        self.uwb_y = np.where(accept, uy, self.uwb_y)
        if self.uwb_gain == c(1.0):
            nx, ny = ux, uy
        else:
            nx = self.x + self.uwb_gain * (ux - self.x)
            ny = self.y + self.uwb_gain * (uy - self.y)
        self.x = np.where(accept, nx, self.x)
        self.y = np.where(accept, ny, self.y)
        self.age["uwb"] = np.where(accept, 0, np.minimum(self.age["uwb"] + 1, AGE_LIMIT))

        # 6. staleness
        stale = {name: self.age[name] > self.timeout[name] for name in ("enc", "imu", "uwb")}
        stale["mag"] = (self.age["mag"] > self.timeout["mag"]) & (self.mag_gain > zero)
        meas = {"x": self.x.copy(), "y": self.y.copy(), "theta": self.theta.copy(),
                "v": self.v.copy(), "omega": self.omega.copy()}
        sensors = {"gyro_rate": self.rate.copy(), "uwb_x": self.uwb_x.copy(), "uwb_y": self.uwb_y.copy(),
                   "sensor_flags": flags.astype(np.uint32), "stale": stale}
        return meas, sensors
