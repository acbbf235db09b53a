"""Simulated sensors: the raw values of design §8 produced from the true plant state.

``kind = "exact"`` gives the measured-state frame (the true state rounded to float32,
theta wrapped), as the paper's simulation. ``kind = "raw"`` gives the frames the
firmware reads (docs/sensors.md, "The front-end step by step", documents their fields):

- encoders: floor(sign * phi * CPR / 2 pi) mod 2^16 of each wheel angle (quantisation
  and wrap-around), read every period unless dropped;
- gyro: round(LSB * (omega in deg/s + bias + noise)), clipped to the int16 range as the
  MPU-9150 saturates, as the big-endian register pair 0x47, 0x48;
- magnetometer: the horizontal field B (cos(north - theta), sin(north - theta)) in LSB
  with noise, little-endian int16 pairs (used by the firmware when its mag_gain > 0);
- UWB: ranges to the three anchors, noisy and rounded to mm, sampled at ``uwb_rate``
  and delivered ``uwb_latency`` later with that age, or dropped.

Physical facts the firmware is configured with (CPR, gyro full scale, anchor positions,
wheel geometry for the encoders) are taken from the controller's frontend section,
so the simulated hardware is the one the firmware expects. Randomness is seeded per
robot, robot i of a run using the seed given for it, and within a robot each sensor
draws from its own stream (STREAMS, spawned from the seed), so two scenarios or two
controllers with the same seed see the same noise on every sensor they share: a
faster UWB leaves the gyro's samples as they were (common random numbers).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import GYRO_LSB_PER_DPS, ControllerConfig
from ..golden.frontend import RAW_FIELDS
from ..numerics import wrap_f64


@dataclass(frozen=True)
class SensorSim:
    """The sensor models of a scenario's [sensors] table."""

    kind: str = "exact"           # "exact" or "raw"
    gyro_bias_dps: float = 0.0    # deg/s, constant (the firmware calibrates it away)
    gyro_noise_dps: float = 0.0   # deg/s, white, per sample
    imu_dropout: float = 0.0      # probability a gyro sample is missing
    enc_dropout: float = 0.0      # probability an encoder read is missing
    mag_field_lsb: float = 200.0  # horizontal field strength in magnetometer LSB (0.3 uT each)
    mag_noise_lsb: float = 0.0
    uwb_rate: float = 10.0        # Hz
    uwb_latency: float = 0.0      # s, delivered this much later, with this age
    uwb_noise_mm: float = 0.0     # range noise std, mm
    uwb_dropout: float = 0.0      # probability a UWB report is lost


def validate_sensor_sim(s: SensorSim) -> list[str]:
    broken = []
    if s.kind not in ("exact", "raw"):
        broken.append(f"sensors.kind = {s.kind!r} is not 'exact' or 'raw'")
    for name in ("gyro_noise_dps", "mag_noise_lsb", "uwb_noise_mm", "uwb_latency", "mag_field_lsb"):
        if not (getattr(s, name) >= 0 and np.isfinite(getattr(s, name))):
            broken.append(f"sensors.{name} = {getattr(s, name)!r} violates >= 0 and finite")
    for name in ("imu_dropout", "enc_dropout", "uwb_dropout"):
        if not (0 <= getattr(s, name) < 1):
            broken.append(f"sensors.{name} = {getattr(s, name)!r} violates 0 <= p < 1")
    if not (s.uwb_rate > 0 and np.isfinite(s.uwb_rate)):
        broken.append(f"sensors.uwb_rate = {s.uwb_rate!r} violates uwb_rate > 0")
    if not np.isfinite(s.gyro_bias_dps):
        broken.append(f"sensors.gyro_bias_dps = {s.gyro_bias_dps!r} violates finite")
    return broken


#: a robot's random streams, one per sensor quantity, spawned in this order from its
#: seed (a stream added later goes at the end, leaving the others' draws unchanged)
STREAMS = ("enc_dropout", "gyro_noise", "imu_dropout", "mag_noise", "uwb_noise", "uwb_dropout")


def _round_i16(v: np.ndarray) -> np.ndarray:
    """To the nearest integer (ties to even) within the int16 range, as floats; a NaN
    stays one. (np.clip(np.round(v), ...) gives the same values: the ufuncs directly
    skip their Python wrappers, called a few times a period.)"""
    return np.minimum(np.maximum(np.rint(v), -32768.0), 32767.0)


def _i16_bytes_be(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    u = v.astype(np.int64) & 0xFFFF
    return (u >> 8).astype(np.uint8), (u & 0xFF).astype(np.uint8)


class RawSensors:
    """Raw frames for N robots from the plant state (rows x, y, theta, v, omega, phiL, phiR)."""

    def __init__(self, sim: SensorSim, cfg: ControllerConfig, seeds, Ts: float):
        f = cfg.frontend
        self.sim, self.f, self.Ts = sim, f, Ts
        self.n = len(seeds)
        children = [np.random.SeedSequence(int(s)).spawn(len(STREAMS)) for s in seeds]
        self.rng = {name: [np.random.default_rng(c[j]) for c in children] for j, name in enumerate(STREAMS)}
        self.lsb = GYRO_LSB_PER_DPS[f.gyro_full_scale]
        self.anchors = np.array(f.anchors, float)
        self.uwb_period = max(1, int(round(1.0 / (sim.uwb_rate * Ts))))
        self.uwb_delay = int(round(sim.uwb_latency / Ts))
        self.uwb_age_ms = int(round(sim.uwb_latency * 1000.0))
        self.pending: list[tuple[int, np.ndarray, np.ndarray]] = []   # (due step, ranges (3, N), delivered)
        self.uwb_off = False         # an uwb-off event (sim/events.py): nothing more is measured

    def _normal(self, stream: str, scale: float, rows: int = 1) -> np.ndarray:
        if scale == 0:
            return np.zeros((rows, self.n))
        return np.stack([g.normal(0.0, scale, rows) for g in self.rng[stream]], axis=1)

    def _drop(self, stream: str, p: float) -> np.ndarray:
        if p == 0:
            return np.zeros(self.n, bool)
        return np.array([g.random() < p for g in self.rng[stream]])

    def _normals(self, stream: str, scale: float, rows: int, count: int) -> np.ndarray | None:
        """``count`` draws of ``_normal(stream, scale, rows)`` at once, (count, rows, N): a
        robot's generator gives the same values drawn together as one call at a time."""
        if scale == 0:
            return None
        return np.stack([g.normal(0.0, scale, rows * count).reshape(count, rows) for g in self.rng[stream]], axis=2)

    def _drops(self, stream: str, p: float, count: int) -> np.ndarray | None:
        """``count`` draws of ``_drop(stream, p)`` at once, (count, N) as uint8."""
        if p == 0:
            return None
        return np.stack([g.random(count) < p for g in self.rng[stream]], axis=1).astype(np.uint8)

    def uwb_samples(self, k: int, steps: int) -> int:
        """How many UWB samples periods k .. k + steps - 1 take."""
        if self.uwb_off or steps <= 0:
            return 0
        first = -(-k // self.uwb_period) * self.uwb_period
        return 0 if first >= k + steps else (k + steps - 1 - first) // self.uwb_period + 1

    def predraw(self, k: int, steps: int) -> dict[str, np.ndarray | None]:
        """Every random draw ``measure`` would make in periods k .. k + steps - 1, taken
        now from the same streams in the same order (the C loop's frames use them:
        host/csrc/wmr_loop.c); None for a stream that is off. The streams are then where
        those periods' ``measure`` calls would have left them."""
        s = self.sim
        samples = self.uwb_samples(k, steps)
        gyro = self._normals("gyro_noise", s.gyro_noise_dps, 1, steps)
        return {"enc_drop": self._drops("enc_dropout", s.enc_dropout, steps),
                "gyro_noise": None if gyro is None else gyro[:, 0, :].copy(),      # (steps, N)
                "imu_drop": self._drops("imu_dropout", s.imu_dropout, steps),
                "mag_noise": self._normals("mag_noise", s.mag_noise_lsb, 2, steps),
                "uwb_noise": self._normals("uwb_noise", s.uwb_noise_mm, 3, samples) if samples else None,
                "uwb_drop": self._drops("uwb_dropout", s.uwb_dropout, samples) if samples else None}

    def measure(self, k: int, state: np.ndarray) -> dict:
        """Period ``k``'s measurements, the random draws included, before they are
        encoded as a frame's bytes (:meth:`frame`; the HIL's device models take them
        here): the encoders' and the IMU's freshness, the gyro's int16 reading (its
        sampled rate in deg/s kept in ``gyro_dps``), the magnetometer's (``mag_lsb``),
        the UWB ranges delivered now ("uwb_range_mm": three int32 rows) and to which
        robots ("uwb_fresh")."""
        s, f = self.sim, self.f
        x, y, theta, _, omega = state[:5]
        m: dict = {"enc_fresh": (~self._drop("enc_dropout", s.enc_dropout)).astype(np.uint8)}
        dps = np.degrees(omega) + s.gyro_bias_dps + self._normal("gyro_noise", s.gyro_noise_dps)[0]
        self.gyro_dps = dps          # the physical rate sampled (the HIL's MPU-9150 quantises it itself)
        m["gyro"] = _round_i16(dps * self.lsb)
        m["imu_fresh"] = (~self._drop("imu_dropout", s.imu_dropout)).astype(np.uint8)
        field_angle = f.mag_north - theta
        noise = self._normal("mag_noise", s.mag_noise_lsb, 2)
        mx = _round_i16(s.mag_field_lsb * np.cos(field_angle) + noise[0])
        my = _round_i16(s.mag_field_lsb * np.sin(field_angle) + noise[1])
        self.mag_lsb = (mx, my)      # the field sampled (the HIL's AK8975 measures it)
        # UWB: sample now, deliver later
        if k % self.uwb_period == 0 and not self.uwb_off:
            d = np.hypot(x[None, :] - self.anchors[:, 0:1], y[None, :] - self.anchors[:, 1:2])
            mm = np.round(d * 1000.0 + self._normal("uwb_noise", s.uwb_noise_mm, 3))
            self.pending.append((k + self.uwb_delay, mm.astype(np.int64), ~self._drop("uwb_dropout", s.uwb_dropout)))
        fresh = np.zeros(self.n, np.uint8)
        ranges = [np.zeros(self.n, np.int32) for _ in range(3)]
        while self.pending and self.pending[0][0] <= k:
            _, mm, ok = self.pending.pop(0)
            ranges = [np.where(ok, mm[i], ranges[i]).astype(np.int32) for i in range(3)]
            fresh = np.where(ok, 1, fresh).astype(np.uint8)
        m["uwb_fresh"], m["uwb_range_mm"] = fresh, ranges
        return m

    def frame(self, k: int, state: np.ndarray) -> dict[str, np.ndarray]:
        m = self.measure(k, state)
        f = self.f
        phiL, phiR = state[5:7]
        frame: dict[str, np.ndarray] = {}
        counts_per_rad = f.cpr / (2.0 * np.pi)
        frame["enc_L"] = (np.floor(f.enc_sign_L * phiL * counts_per_rad).astype(np.int64) & 0xFFFF).astype(np.uint16)
        frame["enc_R"] = (np.floor(f.enc_sign_R * phiR * counts_per_rad).astype(np.int64) & 0xFFFF).astype(np.uint16)
        frame["enc_fresh"] = m["enc_fresh"]
        frame["gyro_zout_h"], frame["gyro_zout_l"] = _i16_bytes_be(m["gyro"])
        frame["imu_fresh"] = m["imu_fresh"]
        mx, my = self.mag_lsb
        frame["mag_xh"], frame["mag_xl"] = _i16_bytes_be(mx)
        frame["mag_yh"], frame["mag_yl"] = _i16_bytes_be(my)
        frame["mag_fresh"] = np.ones(self.n, np.uint8)
        frame["uwb_fresh"] = m["uwb_fresh"]
        for i in range(3):
            frame[f"uwb_range_mm{i}"] = m["uwb_range_mm"][i]
        frame["uwb_age_ms"] = np.full(self.n, self.uwb_age_ms, np.uint16)
        assert set(frame) == set(RAW_FIELDS)
        return frame


def measure_exact(state: np.ndarray) -> dict[str, np.ndarray]:
    """The measured-state frame of the exact-state sensor: float32 values, theta wrapped in
    float64 before the rounding, as a heading sensor would report it."""
    x, y, theta, v, omega = state[:5]
    return {f: np.asarray(a, np.float32) for f, a in zip(("x", "y", "theta", "v", "omega"),
                                                         (x, y, wrap_f64(theta), v, omega))}
