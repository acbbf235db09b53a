"""The golden model of the double closed-loop controller: the step of design §7 in its
blocks (``Controller._step``, block for block as firmware/core/wmr.c's ``wmr_step``),
modes and faults (design §9).

One :class:`Controller` holds N robots (arrays of shape (N,)); a scalar run is N = 1
and a batch is the very same arithmetic on longer arrays, so batch results are
bit-identical to N scalar runs. The step's order, its faults by priority and what it
records in each mode: docs/design.md, "The step in this code".
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple

import numpy as np

from ..config import ControllerConfig, ReferenceConfig, validate_controller, validate_reference
from .frontend import SF_EST_STARTING, FrontEnd, pwm_outputs
from .inner import VELOCITY_LAWS, ChannelState, LawTime, VelocityLaw
from ..numerics import THETA_DOMAIN, Numerics, numerics
from .outer import held_outer, outer_gains, outer_loop
from .reference import Reference


class Mode(IntEnum):
    IDLE = 0
    RUN = 1
    FAULT = 2


class Fault(IntEnum):
    NONE = 0
    BAD_INPUT = 1      # a measured value non-finite or outside its domain
    NONFINITE = 2      # a computed value or state non-finite
    DIVERGENCE = 3     # tracking error beyond a Safety bound
    STALE_ENCODER = 4  # no fresh encoder sample within frontend.enc_timeout
    STALE_IMU = 5      # no fresh gyro sample within frontend.imu_timeout
    STALE_UWB = 6      # no accepted UWB fix within frontend.uwb_timeout
    STALE_MAG = 7      # no fresh magnetometer sample within frontend.mag_timeout (mag_gain > 0)
    LINK_LOST = 8      # the firmware's host link was silent while RUN (firmware/app only)
    STALE_INPUT = 9    # frames mode: no SENSOR_FRAME or MEASURED_FRAME within the link timeout while RUN (firmware/app only)

    @property
    def label(self) -> str:
        return "" if self is Fault.NONE else self.name.lower()


CHANNEL_FIELDS = ("z1", "z2", "yhat", "dhat", "I", "s", "e", "e1", "u")
CHANNEL_PREFIX = {"v": "v_", "omega": "w_"}
#: every field a step outputs, in the order of the CSV columns after k, t and the plant state
OUTPUT_FIELDS = (
    ("xr", "yr", "thetar", "xe", "ye", "thetae", "ex", "ey", "vK", "omegaK",
     "tauL", "tauR", "dutyL", "dutyR", "mode", "fault")
    + tuple("v_" + f for f in CHANNEL_FIELDS)
    + tuple("w_" + f for f in CHANNEL_FIELDS)
)
#: the sensor front-end's and PWM stage's outputs, after OUTPUT_FIELDS in run files
SENSOR_FIELDS = ("meas_x", "meas_y", "meas_theta", "meas_v", "meas_omega", "gyro_rate", "uwb_x", "uwb_y",
                 "sensor_flags", "pwmL", "pwmR", "dirL", "dirR")
#: integer outputs and their types; every other output is a float of the numeric mode
INT_FIELDS = {"mode": np.int8, "fault": np.int8, "sensor_flags": np.uint32, "pwmL": np.uint32,
              "pwmR": np.uint32, "dirL": np.int8, "dirR": np.int8}
ALL_FIELDS = OUTPUT_FIELDS + SENSOR_FIELDS
#: the float-valued outputs
FLOAT_FIELDS = tuple(f for f in ALL_FIELDS if f not in INT_FIELDS)
MEASURED_FIELDS = ("x", "y", "theta", "v", "omega")
STALE_FAULTS = (("enc", Fault.STALE_ENCODER), ("imu", Fault.STALE_IMU), ("uwb", Fault.STALE_UWB),
                ("mag", Fault.STALE_MAG))


class Wheels(NamedTuple):
    """What a step gives the wheels (block 6): duties, applied torques, the sign of each
    wheel's saturation before any scaling (or 0), and the applied channel inputs."""
    dutyL: np.ndarray
    dutyR: np.ndarray
    tauL: np.ndarray
    tauR: np.ndarray
    satL: np.ndarray
    satR: np.ndarray
    u_v: np.ndarray
    u_w: np.ndarray


def converted(value, dtype):
    """A state value with its floats in ``dtype`` (float32 -> float64 is exact)."""
    if isinstance(value, ChannelState):
        return ChannelState(*(converted(a, dtype) for a in value))
    if isinstance(value, dict):
        return {k: converted(a, dtype) for k, a in value.items()}
    a = np.array(value, copy=True)
    return a.astype(dtype) if np.issubdtype(a.dtype, np.floating) else a


class Controller:
    """N robots' controllers in one numeric mode."""

    #: what a step or a mode change writes; everything else derives from the configuration
    STATE_ATTRS = ("mode", "fault", "fresh", "k_run", "state")

    def __init__(self, cfg: ControllerConfig, ref: ReferenceConfig, mode: str | Numerics = "f32", n: int = 1):
        self.num = num = numerics(mode) if isinstance(mode, str) else mode
        validate_controller(cfg, num.dtype)
        validate_reference(ref, num.dtype)
        self.cfg, self.n = cfg, n
        c = num.c
        self.Ts = c(cfg.Ts)
        self.outer = outer_gains(num, cfg.kx, cfg.ky, cfg.ktheta)
        law = VELOCITY_LAWS[cfg.velocity_loop]
        #: each channel's velocity law (C: ctx->ch[WMR_CH_V], ctx->ch[WMR_CH_OMEGA])
        self.laws: dict[str, VelocityLaw] = {"v": law(num, cfg.v), "omega": law(num, cfg.omega)}
        self.tau_max = c(cfg.tau_max)
        self.unlimited = bool(np.isinf(self.tau_max))
        with np.errstate(over="ignore"):   # a bound beyond sqrt(FLT_MAX) squares to inf, as in C
            self.max_pos_sq = c(cfg.safety.max_position_error) * c(cfg.safety.max_position_error)
        self.max_e = {"v": c(cfg.safety.max_v_error), "omega": c(cfg.safety.max_omega_error)}
        self.constant_eso_gain = cfg.eso_gain == "constant"
        self.saturation = cfg.saturation
        self.emf_duty = c(cfg.emf_duty)
        self.emf_v = self.emf_duty / c(cfg.frontend.wheel_radius)
        self.emf_w = self.emf_v * c(cfg.frontend.half_track)
        self.ref = Reference(ref, cfg.Ts, num, n)
        self.frontend = FrontEnd(cfg, num, n)
        self.pwm_arr = cfg.pwm.arr
        self.pwm_deadband = c(cfg.pwm.deadband)
        self.reset()

    # --- modes --------------------------------------------------------------------
    def reset(self) -> None:
        """All robots to IDLE, fault cleared, states zeroed, reference at its start."""
        zero = np.zeros(self.n, self.num.dtype)
        self.mode = np.full(self.n, Mode.IDLE, np.int8)
        self.fault = np.full(self.n, Fault.NONE, np.int8)
        self.fresh = np.zeros(self.n, bool)
        self.k_run = np.zeros(self.n, np.int64)
        self.state = {ch: ChannelState(zero, zero, zero, zero, zero) for ch in self.laws}
        self.ref.reset()
        self.frontend.reset()

    def ready(self) -> np.ndarray:
        """The robots a start would not refuse as not ready (the C core's wmr_ready)."""
        return self.frontend.ready().copy()

    def start(self, mask=None) -> np.ndarray:
        """IDLE -> RUN (a FAULT stays latched until reset); the next step initialises.
        A robot fed raw frames starts only once its gyro bias is calibrated. Returns the
        robots that entered RUN."""
        mask = self._mask(mask) & (self.mode == Mode.IDLE) & self.frontend.ready()
        self.mode[mask] = Mode.RUN
        self.fresh[mask] = True
        self.ref.reset(mask)
        return mask

    def stop(self, mask=None) -> None:
        """RUN -> IDLE."""
        mask = self._mask(mask) & (self.mode == Mode.RUN)
        self.mode[mask] = Mode.IDLE

    def copy_state_from(self, other: "Controller") -> None:
        """Take over the state of ``other`` (same configuration, any numeric mode), so that
        this controller's next step starts exactly where ``other``'s does: MIL-f64 stepped
        from MIL-f32's state (lockstep's per-step check)."""
        dtype = self.num.dtype
        for obj, src in ((self, other), (self.ref, other.ref), (self.frontend, other.frontend)):
            for name in type(obj).STATE_ATTRS:
                setattr(obj, name, converted(getattr(src, name), dtype))

    def _mask(self, mask) -> np.ndarray:
        return np.ones(self.n, bool) if mask is None else np.asarray(mask, bool)

    # --- the step -----------------------------------------------------------------
    def pose_covariance(self) -> dict[str, np.ndarray]:
        """The estimator's covariance of the pose after the last step (frontend.POSE_COVARIANCE)."""
        from .frontend import POSE_COVARIANCE
        return {c: self.frontend.P[e].astype(np.float64) for c, e in POSE_COVARIANCE.items()}

    def step(self, k: int, frame: dict[str, np.ndarray], kind: str = "measured") -> dict[str, np.ndarray]:
        """One control period for all robots. ``kind`` "measured": ``frame`` maps
        MEASURED_FIELDS to arrays; "raw": the raw sensor fields of golden.frontend."""
        with np.errstate(all="ignore"):
            return self._step(int(k), frame, kind)

    def _step(self, k: int, frame: dict[str, np.ndarray], kind: str) -> dict[str, np.ndarray]:
        """The blocks of design §7 in order; firmware/core/wmr.c's wmr_step has the same."""
        num = self.num
        held = dict(self.state)
        active = self.mode == Mode.RUN
        fresh = active & self.fresh
        self.k_run = np.where(fresh, np.int64(k), self.k_run)
        # 1. measured state
        meas, sensors = self._measured_state(frame, kind)
        bad_input = unusable(num, meas)
        theta_m = num.wrap_near(meas["theta"])     # a measured heading is most often wrapped already
        # 2. reference at t_k
        n_run = k - self.k_run
        t = n_run.astype(num.dtype) * self.Ts
        vr, omegar = self.ref.velocities(n_run)
        # 3. outer loop; 4. the states used
        o = outer_loop(num, self.outer, meas["x"], meas["y"], theta_m, self.ref.xr, self.ref.yr, self.ref.thetar,
                       vr, omegar)
        o = held_outer(num, o, (sensors["sensor_flags"] & SF_EST_STARTING) != 0, vr, omegar)
        yK, y = {"v": o.vK, "omega": o.omegaK}, {"v": meas["v"], "omega": meas["omega"]}
        st = self._states_used(fresh, yK, y)
        # 5. channel laws; 6. the wheels' inputs; 7. state updates
        law = self._laws(st, yK, y)
        w = self._wheel_inputs(law["v"].u_cmd, law["omega"].u_cmd, meas["v"], meas["omega"])
        new = self._state_updates(t, yK, w, law, st)
        out = self._computed_outputs(o, w, st, law)
        # 8. faults
        fault_now = self._step_fault(active, bad_input, sensors["stale"], out, o, law, new)
        commit = active & (fault_now == Fault.NONE)
        # commit: new states where the step succeeded, else the states held before it
        for ch in self.laws:
            self.state[ch] = ChannelState(*(np.where(commit, a, b) for a, b in zip(new[ch], held[ch])))
        self.ref.advance(vr, omegar, commit)
        self.fresh &= ~active
        faulted = fault_now != Fault.NONE
        self.mode = np.where(faulted, np.int8(Mode.FAULT), self.mode).astype(np.int8)
        self.fault = np.where(faulted, fault_now, self.fault).astype(np.int8)
        return self._shown_outputs(out, commit, commit | (fault_now == Fault.DIVERGENCE), st, held, meas, sensors)

    def _measured_state(self, frame: dict[str, np.ndarray], kind: str):
        """1. The measured state, as arrays of the mode: the frame's, or the front-end's
        estimate from a raw frame; and what the sensors say (nothing for a measured frame)."""
        num = self.num
        if kind == "raw":
            meas, sensors = self.frontend.process(frame)
        elif kind == "measured":
            meas = frame
            z = np.zeros(self.n, num.dtype)
            no = np.zeros(self.n, bool)
            sensors = {"gyro_rate": z, "uwb_x": z, "uwb_y": z, "sensor_flags": np.zeros(self.n, np.uint32),
                       "stale": {"enc": no, "imu": no, "uwb": no, "mag": no}}
        else:
            raise ValueError(f"unknown frame kind {kind!r}")
        return {f: num.arr(meas[f]) for f in MEASURED_FIELDS}, sensors

    def _states_used(self, fresh, yK, y) -> dict[str, ChannelState]:
        """4. The states a step starts from: those held, or on the first step in RUN the
        law's start (the ISMC's TD at the command and ESO at the measurement; the
        baselines' 0)."""
        st = {}
        for ch, law in self.laws.items():
            init = law.start(yK[ch], y[ch])
            st[ch] = ChannelState(*(np.where(fresh, a, b) for a, b in zip(init, self.state[ch])))
        return st

    def _laws(self, st, yK, y) -> dict:
        """5. Each channel's velocity law with the states of step k."""
        return {ch: law.law(st[ch], yK[ch], y[ch]) for ch, law in self.laws.items()}

    def _wheel_inputs(self, u_v_cmd, u_w_cmd, v, omega) -> Wheels:
        """6. What the wheels get: H^-1 of the channel commands, the back-EMF feedforward,
        the duty saturation (per wheel, or scaling both in the commanded direction), the
        torques that leaves and the channels' applied inputs."""
        c = self.num.c
        zero, half = c(0.0), c(0.5)
        tau_cmd = {"L": (u_v_cmd - u_w_cmd) * half, "R": (u_v_cmd + u_w_cmd) * half}
        duty, tau, sat = {}, {}, {}
        raw = {w: tau_cmd[w] / self.tau_max for w in ("L", "R")}
        ff = {}
        if self.emf_duty > zero:
            # the back-EMF's duty at the measured wheel speeds (v -+ b omega) / r
            ff = {"L": self.emf_v * v - self.emf_w * omega, "R": self.emf_v * v + self.emf_w * omega}
            raw = {w: raw[w] + ff[w] for w in ("L", "R")}
        unscaled = dict(raw)
        if self.saturation == "direction":
            aL, aR = np.abs(raw["L"]), np.abs(raw["R"])
            most = np.where(aL > aR, aL, aR)            # as C: a NaN never passes most > 1
            over = most > c(1.0)
            raw = {w: np.where(over, raw[w] / most, raw[w]) for w in ("L", "R")}
        for w in ("L", "R"):
            sat[w] = self.num.sign(np.where(np.abs(unscaled[w]) > c(1.0), unscaled[w], zero))
            duty[w] = np.where(raw[w] > c(1.0), c(1.0), np.where(raw[w] < c(-1.0), c(-1.0), raw[w]))
            if self.unlimited:
                tau[w] = tau_cmd[w]
            else:
                tau[w] = (duty[w] - ff[w]) * self.tau_max if ff else duty[w] * self.tau_max
        return Wheels(duty["L"], duty["R"], tau["L"], tau["R"], sat["L"], sat["R"],
                      tau["L"] + tau["R"], tau["R"] - tau["L"])

    def _state_updates(self, t, yK, w: Wheels, law, st) -> dict[str, ChannelState]:
        """7. The states after the step, each channel's law's update (the ISMC's TD, ESO
        and integral; the PI's integral; nothing for ideal), the integral held while its
        push would deepen a wheel's saturation: v pushes both wheels alike, omega them apart."""
        num, zero = self.num, self.num.c(0.0)
        push_v = num.sign(law["v"].fal_e)
        push_w = num.sign(law["omega"].fal_e)
        hold = {"v": (push_v * w.satL > zero) | (push_v * w.satR > zero),
                "omega": (-push_w * w.satL > zero) | (push_w * w.satR > zero)}
        u_applied = {"v": w.u_v, "omega": w.u_w}
        time = LawTime(self.Ts, t, self.constant_eso_gain)
        return {ch: vl.update(time, st[ch], law[ch], yK[ch], u_applied[ch], hold[ch]) for ch, vl in self.laws.items()}

    def _computed_outputs(self, o, w: Wheels, st, law) -> dict[str, np.ndarray]:
        """The fields the step computed, before the fault check reads them (the reference
        at t_k, the outer loop's, the wheels', each channel's states used and law)."""
        out = {"xr": self.ref.xr, "yr": self.ref.yr, "thetar": self.ref.thetar, "xe": o.xe, "ye": o.ye,
               "thetae": o.thetae, "ex": o.ex, "ey": o.ey, "vK": o.vK, "omegaK": o.omegaK,
               "tauL": w.tauL, "tauR": w.tauR, "dutyL": w.dutyL, "dutyR": w.dutyR}
        u_applied = {"v": w.u_v, "omega": w.u_w}
        for ch, p in CHANNEL_PREFIX.items():
            s_, l_ = st[ch], law[ch]
            out.update({p + "z1": s_.z1, p + "z2": s_.z2, p + "yhat": s_.yhat, p + "dhat": s_.dhat,
                        p + "I": s_.I, p + "s": l_.s, p + "e": l_.e, p + "e1": l_.e1,
                        p + "u": u_applied[ch]})
        return out

    def _step_fault(self, active, bad_input, stale, out, o, law, new) -> np.ndarray:
        """8. The step's fault, by priority: bad input, then a stale sensor (encoder, IMU,
        UWB, magnetometer), then a value not finite, then a divergence; none outside RUN."""
        finite = np.ones(self.n, bool)
        for a in list(out.values()) + [a for ch in new for a in new[ch]]:
            finite &= np.isfinite(a)
        diverged = ((o.xe * o.xe + o.ye * o.ye > self.max_pos_sq)
                    | (np.abs(law["v"].e) > self.max_e["v"])
                    | (np.abs(law["omega"].e) > self.max_e["omega"]))
        fault_now = np.where(~finite, Fault.NONFINITE, np.where(diverged, Fault.DIVERGENCE, Fault.NONE))
        for name, code in reversed(STALE_FAULTS):
            fault_now = np.where(stale[name], code, fault_now)
        fault_now = np.where(bad_input, Fault.BAD_INPUT, fault_now).astype(np.int8)
        return np.where(active, fault_now, np.int8(Fault.NONE))

    def _shown_outputs(self, out, commit, shown, st, held, meas, sensors) -> dict[str, np.ndarray]:
        """The outputs as the step leaves them: duty and torque only from a successful RUN
        step; the computed fields and the states used also from a divergence step;
        otherwise 0 and the states held before it. Then mode, fault, the measurement, the
        sensors' fields and the PWM registers."""
        zero = self.num.c(0.0)
        for name in out:
            out[name] = np.where(commit if name in ("tauL", "tauR", "dutyL", "dutyR") else shown,
                                 out[name], zero)
        for ch, p in CHANNEL_PREFIX.items():
            for f, used, kept in zip(("z1", "z2", "yhat", "dhat", "I"), st[ch], held[ch]):
                out[p + f] = np.where(shown, used, kept)
        out["mode"] = self.mode.copy()
        out["fault"] = self.fault.copy()
        out.update({"meas_" + f: meas[f] for f in MEASURED_FIELDS})
        out.update({f: sensors[f] for f in ("gyro_rate", "uwb_x", "uwb_y", "sensor_flags")})
        for w in ("L", "R"):
            out["pwm" + w], out["dir" + w] = pwm_outputs(out["duty" + w], self.pwm_arr, self.pwm_deadband, self.num)
        return out


def unusable(num: Numerics, meas: dict[str, np.ndarray]) -> np.ndarray:
    """A measurement the step cannot use: a value not finite, or a heading beyond the
    domain the wrap is exact on."""
    finite = np.ones(len(meas["x"]), bool)
    for f in MEASURED_FIELDS:
        finite &= np.isfinite(meas[f])
    return ~finite | ~(np.abs(meas["theta"]) <= num.c(THETA_DOMAIN))
