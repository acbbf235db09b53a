"""Agreement of the float64 golden model with float32 (MIL-f32, SIL, PIL) within
tolerances derived from float32 rounding, in two forms (design §11):

- **per step** (valid on every scenario): MIL-f64 takes MIL-f32's state before each step
  (bit-identical to SIL's: lockstep checks that first) and the same input frame; every
  output and new state of the step must lie within what one step of float32 rounding
  can make of it (``step_bounds``). Where a discontinuity's argument (sign(s), a wheel
  at its duty limit, a divergence bound, a UWB acceptance test) lies within its own
  rounding bound of the threshold, both sides are legitimate: the jump is added to the
  bounds of what follows, or, where it changes a mode or flag, the step is counted as
  "at a threshold" and shown, not compared.
- **closed loop** (only where the loop contracts): the two closed-loop runs side by
  side, below.

Closed loop. Float64 and float32 controllers see identical float32 measurements, so every
difference between their closed loops is controller rounding: relative 2^-24 per
operation and about 100 operations per step. The loops contract (TD |lambda| =
|1 - R Ts + i R Ts| = 0.905 for R Ts = 0.1, sliding 1 - k2 Ts = 0.5, V1 decreasing), so a
per-step perturbation persists for about 1/(1 - 0.905) = 10.5 steps. Hence

    K = 10.5 * 100 * 2^-24 = 6.3e-5 (relative)
    tracking errors (xe, ye, ex, ey, thetae) <= K * max(max |error|, 1)
    applied torques                          <= K * peak |tau|
    absolute positions (x, y, xr, yr)        <= steps * ulp(max |x|)

the last because each float32 reference step rounds xr, yr by at most one ulp, and the
robot follows its own reference. Metrics of the errors agree to the error bound,
torque metrics to 10 K relative.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from ..config import GYRO_LSB_PER_DPS
from ..golden.inner import N_ROUND, U

from .metrics import run_metrics
from .runio import with_mode_names

K = 10.5 * 100 * 2.0 ** -24


@dataclass(frozen=True)
class Check:
    quantity: str
    measured: float
    bound: float

    @property
    def ok(self) -> bool:
        return bool(self.measured <= self.bound)

    def __str__(self) -> str:
        return f"{self.quantity:14s} {self.measured:10.3g} <= {self.bound:10.3g}  {'ok' if self.ok else 'FAIL'}"


def closed_loop_applies(sc, per_step: "StepAgreement | None" = None) -> tuple[bool, str]:
    """Whether the closed-loop bounds below hold for scenario ``sc``, and why (not):
    they assume a contracting loop, in which a rounding difference decays. A quantised
    sensor, a duty limit, a motor model, a jump of omegar or a threshold that the per-step
    check saw within rounding lets the two loops part at one rounding for good."""
    why = []
    if sc.sensors.kind == "raw":
        why.append("raw sensors (quantised encoders, gyro, UWB)")
    if type(sc.actuator).__name__ != "IdealTorque":
        why.append(f"actuator {getattr(sc.actuator, 'kind', type(sc.actuator).__name__)} (duty limit, dead band)")
    if np.isfinite(sc.controller.tau_max):
        why.append(f"duty saturation (tau_max = {sc.controller.tau_max:g})")
    if sc.reference.kind == "square":
        why.append("a square reference (omegar jumps)")
    if per_step is not None and per_step.at_threshold:
        why.append("thresholds within rounding (" + ", ".join(sorted(per_step.at_threshold)) + ")")
    if why:
        return False, "not applied: " + "; ".join(why)
    return True, "applied: exact state, ideal torque, no saturation, continuous reference, no threshold within rounding"


def closed_loop_agreement(ref: dict[str, np.ndarray], other: dict[str, np.ndarray]) -> list[Check]:
    """Checks of run ``other`` against reference run ``ref`` (one robot's columns)."""
    def dmax(f):
        return float(np.max(np.abs(np.asarray(ref[f], float) - np.asarray(other[f], float))))

    def amax(*fs):
        return max(float(np.max(np.abs(np.asarray(ref[f], float)))) for f in fs)

    steps = len(ref["k"])
    err_bound = K * max(amax("xe", "ye", "thetae"), 1.0)
    tau_bound = K * amax("tauL", "tauR")
    pos_bound = steps * float(np.spacing(np.float32(amax("x", "y", "xr", "yr"))))
    checks = [Check(f, dmax(f), err_bound) for f in ("xe", "ye", "ex", "ey", "thetae")]
    checks += [Check(f, dmax(f), tau_bound) for f in ("tauL", "tauR")]
    checks += [Check(f, dmax(f), pos_bound) for f in ("x", "y", "xr", "yr")]
    ma, mb = run_metrics(with_mode_names(ref)), run_metrics(with_mode_names(other))
    for key in ("xe_rms", "xe_std", "ye_rms", "ye_std", "thetae_rms", "thetae_std"):
        checks.append(Check(key, abs(ma[key] - mb[key]), err_bound))
    for key in ("peak_tau", "effort", "eso_peak_v", "eso_peak_w"):
        checks.append(Check(key + " (rel)", abs(ma[key] - mb[key]) / max(abs(ma[key]), 1e-300), 10 * K))
    return checks


# ---- per step: MIL-f64 from the same inputs and state as SIL ---------------------------

#: U, float32's unit roundoff: one rounding of a result of magnitude |a| errs by at most
#: U |a|. N_ROUND, the roundings allowed per magnitude term: each scale below is a sum of
#: the magnitudes of the terms one field's float32 computation adds up (every constant,
#: product and sum rounds once, relative U); the longest chain a term passes through in
#: one step has 8 roundings, and the project's sin, cos, atan and wrap are within 4 ulp
#: (test_numerics). The velocity laws use the same two (golden/inner.py).
#: angles compared on the circle: wrap(a - b) (thetae = +pi_f and -pi_f + 1 ulp agree)
ANGLE_FIELDS = ("thetar", "thetae", "meas_theta", "thetar_state_after")
#: fields that must agree exactly: integers, flags, and what copies an integer
EXACT_FIELDS = ("mode", "fault", "sensor_flags", "dirL", "dirR", "fe_calib_sum_after", "fe_calib_count_after",
                "fe_calibrated_after", "fe_enc_init_after", "fe_prev_L_after", "fe_prev_R_after", "fe_age_enc_after",
                "fe_age_imu_after", "fe_age_mag_after", "fe_age_uwb_after", "mode_after", "fault_after")


def step_bounds(ctrl64, raw_frame, out: dict, after: dict, fresh=False) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(bounds, thresholds) of one step from MIL-f64's values ``out`` (outputs, states used)
    and ``after`` (states left), ``fresh`` where the step entered RUN (its states used
    are then the initial ones, z1 = yK and yhat = y, computed in the step):
    ``bounds[f]`` is the largest |f64 - f32| float32 rounding can make of field f in
    this step, ``thresholds[name]`` is True where a discontinuity's
    argument lies within its own rounding bound of the threshold (so f32 and f64 may take
    different sides, and the jump is added to the bounds of what follows it).

    The propagation is first order: a term computed from inputs with error scale s
    carries s times its slope (fal's steepest slope is 1/sigma^(1-rho), the outer loop's
    cos, sin and 1/sqrt(1+ex^2+ey^2) have slopes <= 1)."""
    cfg, ref, laws = ctrl64.cfg, ctrl64.ref, ctrl64.laws
    a = {f: np.abs(np.asarray(v, float)) for f, v in out.items()}
    fe = cfg.frontend
    two_pi = 2.0 * np.pi
    # the largest reference velocities of the generator (square: as adjusted to whole steps)
    vr = abs(float(ref.v))
    wr = {"circle": abs(float(ref.omega)), "line": 0.0, "figure8": abs(float(ref.omega0)),
          "square": abs(float(getattr(ref, "turn_rate", 0.0)))}[ref.kind]
    Ts = cfg.Ts
    scale: dict[str, np.ndarray] = {}

    # 1. measured state: exact float32 inputs, or the front-end's computation (design §8)
    if raw_frame is None:
        meas_scale = {f: np.zeros_like(a["xe"]) for f in ("x", "y", "theta", "v", "omega")}
    else:
        vb = a["meas_v"] + fe.half_track * a["meas_omega"]           # |wheel speed| r
        meas_scale = {"v": 6.0 * vb, "omega": 6.0 * vb / fe.half_track}
        meas_scale["theta"] = np.full_like(vb, 16.0 * np.pi * (2.0 if fe.mag_gain > 0 else 1.0))
        r = [np.abs(np.asarray(raw_frame[f"uwb_range_mm{i}"], float)) * 1e-3 for i in range(3)]
        ax = [(float(x), float(y)) for x, y in fe.anchors]
        kb = [ax[i][0] ** 2 + ax[i][1] ** 2 - ax[0][0] ** 2 - ax[0][1] ** 2 for i in (1, 2)]
        a11, a12 = 2 * (ax[1][0] - ax[0][0]), 2 * (ax[1][1] - ax[0][1])
        a21, a22 = 2 * (ax[2][0] - ax[0][0]), 2 * (ax[2][1] - ax[0][1])
        det = abs(a11 * a22 - a12 * a21)
        rhs = [abs(kb[0]) + r[0] ** 2 + r[1] ** 2, abs(kb[1]) + r[0] ** 2 + r[2] ** 2]
        fix = {"x": 4.0 * (abs(a22) * rhs[0] + abs(a12) * rhs[1]) / det,
               "y": 4.0 * (abs(a21) * rhs[0] + abs(a11) * rhs[1]) / det}
        for p in ("x", "y"):
            scale["uwb_" + p] = a["uwb_" + p] + fix[p]
            meas_scale[p] = 2.0 * a["meas_" + p] + 4.0 * Ts * a["meas_v"] + fe.uwb_gain * (fix[p] + a["uwb_" + p])
            scale["meas_" + p] = meas_scale[p]
        scale["meas_theta"] = meas_scale["theta"]
        scale["meas_v"], scale["meas_omega"] = meas_scale["v"], meas_scale["omega"]
        scale["gyro_rate"] = 4.0 * a["gyro_rate"] + 4.0 * np.abs(np.asarray(after["fe_bias_after"], float)) * (
            np.pi / 180.0 / GYRO_LSB_PER_DPS[fe.gyro_full_scale])
        scale["fe_bias_after"] = 2.0 * np.abs(np.asarray(after["fe_bias_after"], float))

    # 2.-3. reference and outer loop
    scale["xr"], scale["yr"], scale["thetar"] = np.zeros_like(a["xr"]), np.zeros_like(a["xr"]), np.zeros_like(a["xr"])
    scale["xe"] = a["xr"] + a["meas_x"] + meas_scale["x"]
    scale["ye"] = a["yr"] + a["meas_y"] + meas_scale["y"]
    scale["thetae"] = a["thetar"] + a["meas_theta"] + two_pi + meas_scale["theta"]
    rot = (a["xe"] + a["ye"]) * (2.0 + meas_scale["theta"])
    scale["ex"] = scale["xe"] + scale["ye"] + rot
    scale["ey"] = scale["xe"] + scale["ye"] + rot
    scale["vK"] = vr * (1.0 + scale["thetae"]) + cfg.kx * (a["ex"] + scale["ex"])
    scale["omegaK"] = (8.0 * wr + cfg.ky * vr * (scale["ex"] + scale["ey"] + 4.0)
                       + cfg.ky * cfg.ktheta * (1.0 + scale["thetae"]))
    scale["xr_state_after"] = a["xr"] + 4.0 * vr * Ts
    scale["yr_state_after"] = a["yr"] + 4.0 * vr * Ts
    scale["thetar_state_after"] = a["thetar"] + two_pi

    # 5.-7. channels
    th: dict[str, np.ndarray] = {}
    yK = {"v": "vK", "omega": "omegaK"}
    jump_u = {}
    for ch, p in (("v", "v_"), ("omega", "w_")):
        y = a["meas_" + ch]
        scale[p + "e"] = scale[yK[ch]] + a[yK[ch]] + y + meas_scale[ch]
        scale[p + "s"] = scale[p + "e"] + getattr(cfg, ch).k1 * a[p + "I"] + a[p + "s"]
        scale[p + "e1"] = a[p + "yhat"] + y + meas_scale[ch]
        for f in ("z2", "dhat", "I"):
            scale[p + f] = np.zeros_like(a[p + f])
        scale[p + "z1"] = np.where(fresh, scale[yK[ch]], 0.0)
        scale[p + "yhat"] = np.where(fresh, meas_scale[ch], 0.0)
        # the law's own rounding: its command's scale, its jump, its thresholds
        scale[p + "u_cmd"], jump_u[ch], law_th = laws[ch].command_rounding(a, scale, p, ch)
        th.update(law_th)
    tau_s = 0.5 * (scale["v_u_cmd"] + scale["w_u_cmd"]) + a["tauL"] + a["tauR"]
    tau_j = 0.5 * (jump_u["v"] + jump_u["omega"])
    finite_tau = np.isfinite(cfg.tau_max)
    # the back-EMF feedforward's duty and its error scale (emf_duty (|v| + b |omega|) / r)
    emf = cfg.emf_duty / fe.wheel_radius
    ff = {"L": emf * (np.asarray(out["meas_v"], float) - fe.half_track * np.asarray(out["meas_omega"], float)),
          "R": emf * (np.asarray(out["meas_v"], float) + fe.half_track * np.asarray(out["meas_omega"], float))}
    ff_s = 2.0 * emf * (a["meas_v"] + meas_scale["v"] + fe.half_track * (a["meas_omega"] + meas_scale["omega"]))
    for w in ("L", "R"):
        scale["tau" + w] = tau_s * (2.0 if finite_tau else 1.0) + (2.0 * ff_s * cfg.tau_max if finite_tau else 0.0)
        # direction-keeping saturation divides by the larger duty, which carries its own error
        scaled = 2.0 if cfg.saturation == "direction" else 1.0
        scale["duty" + w] = (scaled * (tau_s / cfg.tau_max + ff_s) + 2.0 * a["duty" + w]) if finite_tau \
            else np.zeros_like(tau_s)
    if finite_tau:
        # the commanded duty before the clamp, recomputed in float64 from the step's values
        u_cmd = {ch: laws[ch].command64({f: np.asarray(out[p + f], float) for f in ("z2", "dhat", "I", "e", "s")})
                 for ch, p in (("v", "v_"), ("omega", "w_"))}
        raw_duty = {"L": 0.5 * (u_cmd["v"] - u_cmd["omega"]) / cfg.tau_max + ff["L"],
                    "R": 0.5 * (u_cmd["v"] + u_cmd["omega"]) / cfg.tau_max + ff["R"]}
        for w in ("L", "R"):
            th["saturation " + w] = (np.abs(np.abs(raw_duty[w]) - 1.0)
                                     <= N_ROUND * U * scale["duty" + w] + tau_j / cfg.tau_max)
        saturated = (np.abs(raw_duty["L"]) > 1.0) | (np.abs(raw_duty["R"]) > 1.0)
    for ch, p in (("v", "v_"), ("omega", "w_")):
        scale[p + "u"] = 2.0 * (scale["tauL"] + scale["tauR"])
        k = getattr(cfg, ch)
        scale[p + "z1_after"] = a[p + "z1"] + scale[p + "z1"] + Ts * a[p + "z2"]
        scale[p + "z2_after"] = a[p + "z2"] + Ts * (2 * k.R ** 2 * (a[p + "z1"] + scale[p + "z1"] + a[yK[ch]]
                                                                    + scale[yK[ch]])
                                                      + 2 * k.R * a[p + "z2"])
        scale[p + "yhat_after"] = a[p + "yhat"] + scale[p + "yhat"] + Ts * (a[p + "dhat"] + k.alpha1 * scale[p + "e1"]
                                                                     + k.b0 * scale[p + "u"])
        scale[p + "dhat_after"] = a[p + "dhat"] + Ts * k.alpha2 * 4.0 * a[p + "e1"] ** 0.5
        fal_e, slope = laws[ch].integrand(a[p + "e"])
        scale[p + "I_after"] = a[p + "I"] + Ts * (slope * scale[p + "e"] + 2.0 * fal_e)

    bounds = {f: N_ROUND * U * s for f, s in scale.items()}
    # the jumps of the discontinuities whose sides may differ
    for w in ("L", "R"):
        bounds["tau" + w] = bounds["tau" + w] + tau_j
        if finite_tau:
            bounds["duty" + w] = bounds["duty" + w] + tau_j / cfg.tau_max
    for ch, p in (("v", "v_"), ("omega", "w_")):
        k = getattr(cfg, ch)
        bounds[p + "u"] = bounds[p + "u"] + 2.0 * tau_j
        bounds[p + "yhat_after"] = bounds[p + "yhat_after"] + Ts * k.b0 * 2.0 * tau_j
        # sqrt|e1| sign(e1) is continuous but not Lipschitz at 0: an error d of e1 moves it
        # by at most min(sqrt(d), d / (2 sqrt|e1|))
        d_e1 = N_ROUND * U * scale[p + "e1"]
        root = 2.0 * np.sqrt(a[p + "e1"])
        moved = np.minimum(np.sqrt(d_e1), d_e1 / np.where(root > 0.0, root, 1.0))
        moved = np.where(root > 0.0, moved, np.sqrt(d_e1))
        bounds[p + "dhat_after"] = bounds[p + "dhat_after"] + Ts * k.alpha2 * moved
        if finite_tau:
            # the integral's hold decides on sign(fal(e)) and on each wheel's saturation
            fal_e, slope = laws[ch].integrand(a[p + "e"])
            sign_near = saturated & (a[p + "e"] <= bounds[p + "e"])
            sat_near = th["saturation L"] | th["saturation R"]
            bounds[p + "I_after"] = bounds[p + "I_after"] + np.where(sat_near | sign_near,
                                                                     Ts * (fal_e + slope * bounds[p + "e"]), 0.0)
    # PWM compare values: the duty's bound in counts, plus one for the rounding to an integer
    for w in ("L", "R"):
        bounds["pwm" + w] = np.floor(bounds.get("duty" + w, 0.0) * (cfg.pwm.arr + 1)) + 1.0
    return bounds, th


def _angle_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = np.remainder(np.asarray(a, float) - np.asarray(b, float) + np.pi, 2.0 * np.pi) - np.pi
    return np.abs(d)


def _mode_thresholds(ctrl64, out: dict, bounds: dict, raw_frame) -> dict[str, np.ndarray]:
    """Thresholds that decide a mode or a flag: the divergence bounds of Safety and the
    UWB acceptance tests, each True where the f64 value lies within its rounding bound."""
    cfg = ctrl64.cfg
    sf = cfg.safety
    xe, ye = np.asarray(out["xe"], float), np.asarray(out["ye"], float)
    pos = np.hypot(xe, ye)
    th = {"divergence bound": (np.abs(pos - sf.max_position_error) <= bounds["xe"] + bounds["ye"])
          | (np.abs(np.abs(np.asarray(out["v_e"], float)) - sf.max_v_error) <= bounds["v_e"])
          | (np.abs(np.abs(np.asarray(out["w_e"], float)) - sf.max_omega_error) <= bounds["w_e"])}
    if raw_frame is not None:
        fe = ctrl64.frontend
        r = [np.asarray(raw_frame[f"uwb_range_mm{i}"], float) * 1e-3 for i in range(3)]
        tol = N_ROUND * U * (fe.range_max + 1.0)
        near = np.zeros_like(r[0], bool)
        for ri in r:
            near |= (np.abs(ri) <= tol) | (np.abs(ri - fe.range_max) <= tol)
        for (i, j), limit in zip(fe.pair, fe.pair_max):
            near |= np.abs(np.abs(r[i] - r[j]) - limit) <= tol
        age = np.asarray(raw_frame["uwb_age_ms"], float) * 1e-3
        near |= np.abs(age - float(fe.uwb_max_age)) <= N_ROUND * U * (age + 1.0)
        near &= np.asarray(raw_frame["uwb_fresh"]) != 0
        ux, uy, _, _ = fe.uwb_fix([raw_frame[f"uwb_range_mm{i}"] for i in range(3)])
        resid = np.abs(np.hypot(ux - fe.a[0][0], uy - fe.a[0][1]) - r[0])
        scale = bounds.get("uwb_x", 0.0) + bounds.get("uwb_y", 0.0) + N_ROUND * U * (np.abs(r[0]) + 1.0)
        near |= np.abs(resid - float(fe.consistency)) <= scale
        th["uwb acceptance"] = near
    return th


@dataclass
class StepAgreement:
    """Per-step agreement of MIL-f64 with MIL-f32 (= SIL) over a run: the worst ratio
    |f64 - f32| / bound of every field, the steps at a threshold, and the first failure."""

    ctrl64: object
    steps: int = 0
    worst: dict = field(default_factory=dict)            # field -> (ratio, step, |d|, bound)
    at_threshold: Counter = field(default_factory=Counter)  # threshold -> steps
    skipped: int = 0                                     # steps whose mode or flags legitimately differ
    failure: str | None = None

    def add(self, k: int, raw_frame, out64: dict, after64: dict, out32: dict, after32: dict, fresh=False) -> None:
        self.steps += 1
        bounds, th = step_bounds(self.ctrl64, raw_frame, out64, after64, fresh)
        th.update(_mode_thresholds(self.ctrl64, out64, bounds, raw_frame))
        running = np.asarray(out64["mode"]) == 1     # Mode.RUN: IDLE and FAULT steps compute nothing
        th = {name: np.asarray(hit) & running for name, hit in th.items()}
        for name, hit in th.items():
            if np.any(hit):
                self.at_threshold[name] += 1
        a = {**out64, **after64}
        b = {**out32, **after32}
        exact_diff = [f for f in EXACT_FIELDS if not np.array_equal(np.asarray(a[f]), np.asarray(b[f]))]
        if exact_diff:
            explained = bool(np.any(th["divergence bound"]) or np.any(th.get("uwb acceptance", False)))
            if explained:
                self.skipped += 1
                return
            if self.failure is None:
                f = exact_diff[0]
                self.failure = (f"step {k}, field {f}: MIL-f64 {np.asarray(a[f]).item()!r} != "
                                f"SIL {np.asarray(b[f]).item()!r} with no threshold within rounding")
            return
        for f, bound in bounds.items():
            if f not in a:
                continue
            if f in ANGLE_FIELDS:
                d = float(np.max(_angle_diff(a[f], b[f])))
            else:
                d = float(np.max(np.abs(np.asarray(a[f], float) - np.asarray(b[f], float))))
            bnd = float(np.max(bound))
            ratio = d / bnd if bnd > 0 else (0.0 if d == 0 else np.inf)
            if ratio > self.worst.get(f, (-1.0,))[0]:
                self.worst[f] = (ratio, k, d, bnd)
            if ratio > 1.0 and self.failure is None:
                self.failure = f"step {k}, field {f}: |MIL-f64 - SIL| = {d:.3g} > bound {bnd:.3g}"

    @property
    def ok(self) -> bool:
        return self.failure is None

    def lines(self, top: int = 4) -> list[str]:
        head = (f"MIL-f64 vs SIL per step (from SIL's state and inputs), {self.steps} steps x "
                f"{len(self.worst)} fields within float32 rounding: {'ok' if self.ok else 'FAIL'}")
        out = [head]
        for f, (ratio, k, d, bnd) in sorted(self.worst.items(), key=lambda kv: -kv[1][0])[:top]:
            out.append(f"  {f:18s} max |d| / bound {ratio:8.3g}  (step {k}: {d:.3g} <= {bnd:.3g})")
        if self.at_threshold:
            out.append("  at a threshold (within rounding, both sides legitimate): "
                       + ", ".join(f"{n} {c} steps" for n, c in sorted(self.at_threshold.items())))
        if self.skipped:
            out.append(f"  {self.skipped} steps not compared: a mode or flag decided at such a threshold")
        if self.failure:
            out.append("  first failure: " + self.failure)
        return out
