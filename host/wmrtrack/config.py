"""Typed parameters of the controller and the plant, and the rules they must obey.

Every value is in SI units (design §2). ``validate_controller`` applies the rules of
design §6 and of the discrete step (§7) in the arithmetic of a numeric mode, so the
float32 golden model and the C core refuse exactly the same parameter sets.
A refused set raises :class:`ConfigError` naming each parameter, its value and the
rule it breaks.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass, field, fields, replace

import numpy as np

from .golden.numerics import numerics, whole_steps


class ConfigError(ValueError):
    """A parameter set, or a scenario file, that cannot be used."""


@dataclass(frozen=True)
class ChannelGains:
    """Inner-loop gains of one velocity channel (Table 1 of the paper)."""

    R: float          # TD bandwidth, 1/s (poles -R +- iR)
    alpha1: float     # ESO linear gain, 1/s
    alpha2: float     # ESO nonlinear gain
    eps: float        # time-varying gain rate, 1/s: g(t) = (2/pi) atan(eps t)
    b0: float         # nominal input gain: v channel 1/(kg m), omega channel 1/(kg m^2)
    k1: float         # ISMC integral gain, 1/s
    k2: float         # ISMC proportional gain on s, 1/s
    k3: float         # ISMC switching gain
    rho: float        # fal exponent, 0 < rho < 1
    sigma: float      # fal linear-zone half width (channel units)
    # The PI baseline (velocity_loop = "pi"): u = (kp e + ki ∫ e) / b0, so that with
    # b0 equal to the plant's gain the loop is s^2 + kp s + ki. The defaults place both
    # poles at -10 rad/s (critically damped, 1.6 Hz): a textbook tuning an engineer would
    # start from, slower than the ISMC's k2 but free of its switching.
    kp: float = 20.0  # PI proportional gain, 1/s
    ki: float = 100.0  # PI integral gain, 1/s^2 (0: a pure P loop)
    # The ISMC's switching term: k3 sign(s) with phi = 0 (the paper), k3 sat(s / phi)
    # with a boundary layer of half width phi > 0 (channel units), which must be wide
    # enough for the discrete loop: (k2 + k1 / sigma^(1 - rho) + k3 / phi) Ts < 2.
    phi: float = 0.0


@dataclass(frozen=True)
class Safety:
    """Divergence bounds of design §9: beyond any of them the controller faults."""

    max_position_error: float = 5.0   # m, |(xe, ye)|
    max_v_error: float = 10.0         # m/s, |vK - v|
    max_omega_error: float = 20.0     # rad/s, |omegaK - omega|


#: MPU-9150 gyro sensitivity, LSB per deg/s, by full-scale range (deg/s), datasheet values
GYRO_LSB_PER_DPS = {250: 131.0, 500: 65.5, 1000: 32.8, 2000: 16.4}


@dataclass(frozen=True)
class FrontEnd:
    """The firmware's sensor front-end and pose estimate (design §8); used for raw frames."""

    wheel_radius: float = 0.0635      # m
    half_track: float = 0.166         # m, b
    cpr: int = 1320                   # encoder counts per wheel revolution (11 lines x 4 x 30:1)
    enc_sign_L: int = 1               # +1 or -1: counter direction for forward rotation
    enc_sign_R: int = 1
    enc_timeout: float = 0.05         # s without a fresh encoder sample -> FAULT stale_encoder
    gyro_full_scale: int = 500        # deg/s: 250, 500, 1000 or 2000
    gyro_calib_samples: int = 100     # standstill samples averaged for the gyro bias
    imu_timeout: float = 0.05         # s
    mag_gain: float = 0.0             # complementary gain of the magnetometer heading; 0 = off
    mag_north: float = 0.0            # rad, direction of magnetic north in the global frame
    mag_timeout: float = 0.5          # s (only when mag_gain > 0)
    anchors: tuple = ((0.0, 0.0), (8.0, 0.0), (0.0, 8.0))   # m, the three UWB anchors
    uwb_margin: float = 0.5           # m, slack of the physical range checks
    uwb_consistency: float = 0.3      # m, largest residual of an accepted fix
    uwb_max_age: float = 0.2          # s, oldest fix accepted
    uwb_timeout: float = 0.5          # s without an accepted fix -> FAULT stale_uwb
    uwb_gain: float = 1.0             # complementary gain of UWB fixes; 1 = raw UWB (the paper)
    odometry: bool = False            # dead-reckon x, y between fixes from encoders + gyro
    # The pose estimate: "complementary" (the gains above; uwb_gain = 1 without odometry is
    # the paper's raw UWB) or "ekf", an extended Kalman filter over (x, y, theta, gyro bias)
    # that predicts with odometry and the gyro and corrects with each UWB fix at the time
    # it was measured (golden/frontend.py). The ekf_* values are its noise model.
    estimator: str = "complementary"
    ekf_uwb_sd: float = 0.05          # m, std of a UWB fix's x and y
    ekf_speed_sd: float = 0.01        # m/s, std of the odometry speed per period
    ekf_gyro_sd: float = 0.002        # rad/s, std of the gyro rate per period
    ekf_bias_walk: float = 2e-5       # rad/s per sqrt(s), random walk of the gyro bias
    ekf_gate: float = 16.0            # largest squared Mahalanobis distance of an accepted fix
    ekf_pos0_sd: float = 0.1          # m, std of x0 and y0
    ekf_theta0_sd: float = 0.02       # rad, std of theta0
    ekf_bias0_sd: float = 0.002       # rad/s, std of the gyro bias left by the calibration
    x0: float = 0.0                   # m, initial pose estimate
    y0: float = 0.0
    theta0: float = 0.0               # rad


@dataclass(frozen=True)
class Pwm:
    """Duty -> timer compare value (TIMx_CCR) and direction bit per wheel."""

    arr: int = 8399                   # auto-reload: 168 MHz / (8399 + 1) = 20 kHz
    deadband: float = 0.0             # fraction of full scale the motor needs to move, in [0, 1)


@dataclass(frozen=True)
class ControllerConfig:
    """Everything the controller (golden model or C core) needs."""

    Ts: float                 # control period, s
    kx: float                 # outer-loop gains (eq. 13), 1/s, 1/m, 1
    ky: float
    ktheta: float
    v: ChannelGains
    omega: ChannelGains
    tau_max: float = math.inf  # wheel torque at |duty| = 1, N m; inf = no saturation
    safety: Safety = field(default_factory=Safety)
    eso_gain: str = "time-varying"  # "time-varying": g(t) of eq. 20; "constant": g = 1
    velocity_loop: str = "dcl"      # "dcl": TD + ESO + ISMC (the paper); "pi": PI loops;
    #                                 "ideal": none, the outer loop's vK, omegaK are the output
    saturation: str = "wheel"       # "wheel": each wheel's duty clipped on its own (the paper's
    #                                 reading); "direction": both scaled by one factor, v : omega kept
    emf_duty: float = 0.0           # duty per rad/s of wheel speed the back-EMF takes (ke N / V_batt),
    #                                 fed forward from the measured wheel speeds; 0 = none
    frontend: FrontEnd = field(default_factory=FrontEnd)
    pwm: Pwm = field(default_factory=Pwm)


@dataclass(frozen=True)
class PlantParams:
    """Physical parameters of the robot (design §3)."""

    m: float = 4.5       # kg
    d: float = 0.2       # m, mass centre ahead of the wheel axle
    r: float = 0.0635    # m, wheel radius
    b: float = 0.166     # m, half the wheel track
    J: float = 0.25      # kg m^2
    caster_offset: float = 0.25  # m, the omni caster ahead of the axle (its rolling distance drives the rollers)

    @property
    def b0_v(self) -> float:
        """Plant input gain of the v channel: 1/(m r)."""
        return 1.0 / (self.m * self.r)

    @property
    def b0_omega(self) -> float:
        """Plant input gain of the omega channel: b/((J - m d^2) r)."""
        return self.b / ((self.J - self.m * self.d ** 2) * self.r)


#: the velocity loops the controller offers (C: wmr_velocity_loop_t, in this order)
VELOCITY_LOOPS = ("dcl", "pi", "ideal")

#: dcl-bl's boundary layers (v in m/s, omega in rad/s), chosen by tools/choose_phi.py
#: (`make choose-phi`; README, "Controllers")
DCL_BL_PHI = (0.3, 0.25)

#: the controllers compared (design §10): name -> (velocity_loop, eso_gain, the ISMC's
#: boundary layers (phi_v, phi_omega), None where the loop has no ISMC)
CONTROLLERS = {
    "dcl": ("dcl", "time-varying", (0.0, 0.0)),      # the paper: g(t) = (2/pi) atan(eps t), k3 sign(s)
    "dcl-const-eso": ("dcl", "constant", (0.0, 0.0)),  # Remark 3's comparison: g = 1
    "dcl-bl": ("dcl", "time-varying", DCL_BL_PHI),   # the paper's with k3 sat(s / phi): no chattering
    "kin-pi": ("pi", "time-varying", None),          # same outer loop, PI velocity loops, no TD/ESO
    "kin-only": ("ideal", "time-varying", None),     # the outer loop alone; the plant follows vK, omegaK
}


def with_controller(cfg: ControllerConfig, name: str) -> ControllerConfig:
    """``cfg`` switched to one of the CONTROLLERS (gains unchanged but the boundary
    layers, which are part of what names an ISMC variant)."""
    if name not in CONTROLLERS:
        raise ConfigError(f"unknown controller {name!r}; expected one of {', '.join(CONTROLLERS)}")
    loop, gain, phi = CONTROLLERS[name]
    cfg = replace(cfg, velocity_loop=loop, eso_gain=gain)
    if phi is not None:
        cfg = replace(cfg, v=replace(cfg.v, phi=phi[0]), omega=replace(cfg.omega, phi=phi[1]))
    return cfg


#: Upper bounds of the failsafes (design §9: no accepted configuration can switch one off):
#: (largest value, why). The C core's wmr.c holds the same numbers in the same order.
SAFETY_LIMITS = {
    "max_position_error": (100.0, "beyond any area UWB anchors cover"),
    "max_v_error": (20.0, "twice the fastest wheeled robot this controller is for"),
    "max_omega_error": (50.0, "about 8 turns per second"),
}
TIMEOUT_LIMITS = {
    "enc_timeout": (1.0, "a robot at 1 m/s may drive at most 1 m on stale wheel speeds"),
    "imu_timeout": (1.0, "the heading integrates the gyro: a second of dead reckoning at most"),
    "mag_timeout": (5.0, "the heading correction is slow; five seconds without it"),
    "uwb_timeout": (5.0, "five seconds of position without a fix"),
    "uwb_max_age": (5.0, "a fix older than five seconds is no position"),
}
#: how a torque beyond tau_max is limited (C: wmr_saturation_t, in this order)
SATURATIONS = ("wheel", "direction")
#: the pose estimators (C: wmr_estimator_t, in this order)
ESTIMATORS = ("complementary", "ekf")
#: periods of odometry displacement the EKF keeps to place a delayed fix (C: WMR_EKF_HISTORY)
EKF_HISTORY = 32
#: upper bounds of the EKF's noise model and gate: far beyond any sensor it is for, and squares
#: that stay well inside float32
EKF_LIMITS = {"ekf_uwb_sd": 100.0, "ekf_speed_sd": 100.0, "ekf_gyro_sd": 100.0, "ekf_bias_walk": 100.0,
              "ekf_gate": 1e6, "ekf_pos0_sd": 100.0, "ekf_theta0_sd": 100.0, "ekf_bias0_sd": 100.0}
#: the control period: long enough for a step, short enough that a 50 ms timeout still counts
TS_LIMITS = (1e-4, 0.1)


def _rules(cfg: ControllerConfig, dt):
    """(parameter, value, holds, rule) for every rule, evaluated in dtype ``dt``."""
    c = dt
    yield "Ts", cfg.Ts, bool(c(TS_LIMITS[0]) <= c(cfg.Ts) <= c(TS_LIMITS[1])), \
        f"{TS_LIMITS[0]:g} <= Ts <= {TS_LIMITS[1]:g} s (the board's period must also match: SET_PARAMS)"
    for name in ("kx", "ky", "ktheta"):
        val = getattr(cfg, name)
        yield name, val, bool(c(val) > c(0)) and np.isfinite(c(val)), f"{name} > 0 and finite"
    yield "tau_max", cfg.tau_max, c(cfg.tau_max) > c(0), "tau_max > 0 (inf = no saturation)"
    for name in ("max_position_error", "max_v_error", "max_omega_error"):
        val, top = getattr(cfg.safety, name), SAFETY_LIMITS[name]
        yield f"safety.{name}", val, bool(c(0) < c(val) <= c(top[0])), f"0 < {name} <= {top[0]:g} ({top[1]})"
    yield "eso_gain", cfg.eso_gain, cfg.eso_gain in ("time-varying", "constant"), \
        "eso_gain is 'time-varying' or 'constant'"
    yield "velocity_loop", cfg.velocity_loop, cfg.velocity_loop in VELOCITY_LOOPS, \
        f"velocity_loop is one of {', '.join(VELOCITY_LOOPS)}"
    yield "saturation", cfg.saturation, cfg.saturation in SATURATIONS, f"saturation is one of {', '.join(SATURATIONS)}"
    yield "emf_duty", cfg.emf_duty, bool(c(0) <= c(cfg.emf_duty) <= c(1)), \
        "0 <= emf_duty <= 1 (duty per rad/s of wheel speed; 0 = no back-EMF feedforward)"
    Ts = c(cfg.Ts)
    for ch in ("v", "omega"):
        g: ChannelGains = getattr(cfg, ch)
        for name in ("R", "alpha1", "alpha2", "eps", "b0", "k1", "k2", "k3", "sigma"):
            val = getattr(g, name)
            yield f"{ch}.{name}", val, bool(c(val) > c(0)) and np.isfinite(c(val)), f"{name} > 0 and finite"
        yield f"{ch}.rho", g.rho, bool(c(0) < c(g.rho) < c(1)), "0 < rho < 1"
        a1, a2 = c(g.alpha1), c(g.alpha2)
        bound = c(0.75) * a1 * a1
        yield f"{ch}.alpha2", g.alpha2, a2 > bound, \
            f"Theorem 3: alpha2 > (3/4)*alpha1^2 = {float(bound):g}"
        rt = c(g.R) * Ts
        yield f"{ch}.R", g.R, rt < c(1), \
            f"forward-Euler stability of the TD: R*Ts < 1 (R*Ts = {float(rt):g})"
        at = a1 * Ts
        yield f"{ch}.alpha1", g.alpha1, at < c(2), \
            f"forward-Euler stability of the ESO: alpha1*Ts < 2 (alpha1*Ts = {float(at):g})"
        yield f"{ch}.kp", g.kp, _pos(c, g.kp), "kp > 0 and finite"
        yield f"{ch}.ki", g.ki, bool(c(g.ki) >= c(0)) and bool(np.isfinite(c(g.ki))), "ki >= 0 and finite"
        yield f"{ch}.phi", g.phi, bool(c(g.phi) >= c(0)) and bool(np.isfinite(c(g.phi))), \
            "phi >= 0 and finite (0: the paper's k3 sign(s))"
        if c(g.phi) > c(0) and bool(c(0) < c(g.rho) < c(1)) and _pos(c, g.sigma):
            # In the boundary layer the step's error e feeds back through k2 s, k1 fal(e)
            # (slope 1/sigma^(1-rho) inside |e| <= sigma) and k3 s/phi: forward Euler of
            # de/dt = -G e is stable only for G Ts < 2. Beyond it the layer must chatter.
            fal_den = numerics("f32" if c == np.float32 else "f64").pow(np.array([c(g.sigma)], c), c(1) - c(g.rho))[0]
            with np.errstate(over="ignore", divide="ignore", invalid="ignore"):   # a tiny phi: inf, refused
                gt = (c(g.k2) + c(g.k1) / fal_den + c(g.k3) / c(g.phi)) * Ts
            yield f"{ch}.phi", g.phi, bool(gt < c(2)), \
                f"a boundary layer that does not chatter: (k2 + k1/sigma^(1-rho) + k3/phi)*Ts < 2 (= {float(gt):g})"
    yield from _frontend_rules(cfg.frontend, cfg.pwm, cfg.Ts, dt)


def _pos(c, val) -> bool:
    return bool(c(val) > c(0)) and bool(np.isfinite(c(val)))


def _frontend_rules(f: FrontEnd, pwm: Pwm, Ts: float, c):
    p = "frontend."
    yield p + "wheel_radius", f.wheel_radius, _pos(c, f.wheel_radius), "wheel_radius > 0 and finite"
    yield p + "half_track", f.half_track, _pos(c, f.half_track), "half_track > 0 and finite"
    yield p + "cpr", f.cpr, isinstance(f.cpr, int) and 1 <= f.cpr <= 65535, "cpr is an integer in 1..65535"
    for name in ("enc_sign_L", "enc_sign_R"):
        yield p + name, getattr(f, name), getattr(f, name) in (-1, 1), f"{name} is +1 or -1"
    for name in ("enc_timeout", "imu_timeout", "mag_timeout", "uwb_timeout", "uwb_max_age"):
        val, top = getattr(f, name), TIMEOUT_LIMITS[name]
        yield p + name, val, bool(c(0) < c(val) <= c(top[0])), f"0 < {name} <= {top[0]:g} s ({top[1]})"
    yield p + "gyro_full_scale", f.gyro_full_scale, f.gyro_full_scale in GYRO_LSB_PER_DPS, \
        "gyro_full_scale is 250, 500, 1000 or 2000 deg/s"
    yield p + "gyro_calib_samples", f.gyro_calib_samples, \
        isinstance(f.gyro_calib_samples, int) and 1 <= f.gyro_calib_samples <= 4096, "gyro_calib_samples in 1..4096"
    yield p + "mag_gain", f.mag_gain, bool(c(0) <= c(f.mag_gain) <= c(1)), "0 <= mag_gain <= 1"
    yield p + "mag_north", f.mag_north, bool(np.isfinite(c(f.mag_north))), "mag_north finite"
    a = [(c(x), c(y)) for x, y in f.anchors] if len(f.anchors) == 3 else []
    finite = len(a) == 3 and all(np.isfinite(x) and np.isfinite(y) for x, y in a)
    det = (a[1][0] - a[0][0]) * (a[2][1] - a[0][1]) - (a[1][1] - a[0][1]) * (a[2][0] - a[0][0]) if finite else c(0)
    yield p + "anchors", f.anchors, finite and bool(np.abs(det) >= c(0.01)), \
        "three finite anchors, not collinear (|det| >= 0.01 m^2)"
    yield p + "uwb_margin", f.uwb_margin, _pos(c, f.uwb_margin), "uwb_margin > 0 and finite"
    yield p + "uwb_consistency", f.uwb_consistency, _pos(c, f.uwb_consistency), "uwb_consistency > 0 and finite"
    yield p + "uwb_gain", f.uwb_gain, bool(c(0) < c(f.uwb_gain) <= c(1)), "0 < uwb_gain <= 1"
    yield p + "estimator", f.estimator, f.estimator in ESTIMATORS, f"estimator is one of {', '.join(ESTIMATORS)}"
    if f.estimator == "ekf":
        yield p + "odometry", f.odometry, bool(f.odometry), "odometry = true with estimator ekf (it predicts with it)"
        for name, top in EKF_LIMITS.items():
            val = getattr(f, name)
            yield p + name, val, bool(c(0) < c(val) <= c(top)), f"0 < {name} <= {top:g}"
        periods = whole_steps(numerics("f32" if c == np.float32 else "f64"), c(f.uwb_max_age) / c(Ts))
        yield p + "uwb_max_age", f.uwb_max_age, periods <= EKF_HISTORY - 1, \
            f"uwb_max_age <= {EKF_HISTORY - 1} Ts with estimator ekf (its history of displacements)"
    for name in ("x0", "y0", "theta0"):
        yield p + name, getattr(f, name), bool(np.isfinite(c(getattr(f, name)))), f"{name} finite"
    yield "pwm.arr", pwm.arr, isinstance(pwm.arr, int) and 1 <= pwm.arr <= 65535, "arr is an integer in 1..65535"
    yield "pwm.deadband", pwm.deadband, bool(c(0) <= c(pwm.deadband) < c(1)), "0 <= deadband < 1"


def validate_controller(cfg: ControllerConfig, dtype=np.float64) -> None:
    """Raise ConfigError listing every rule ``cfg`` breaks, evaluated in ``dtype``."""
    broken = [msg for _, msg in broken_rules(cfg, None, dtype)]
    if broken:
        raise ConfigError("invalid controller parameters:\n  " + "\n  ".join(broken))


def validate_plant(p: PlantParams) -> None:
    """Raise ConfigError listing every physically impossible plant parameter."""
    broken = []
    for f in fields(p):
        val = getattr(p, f.name)
        least, rule = (0.0, ">= 0") if f.name in ("d", "caster_offset") else (None, "> 0")
        ok = math.isfinite(val) and (val >= 0.0 if least is not None else val > 0.0)
        if not ok:
            broken.append(f"plant.{f.name} = {val!r} violates {f.name} {rule} and finite")
    if not broken and p.J - p.m * p.d ** 2 <= 0:
        broken.append(f"plant.J = {p.J!r} violates J - m d^2 > 0 (= {p.J - p.m * p.d ** 2:g})")
    if broken:
        raise ConfigError("invalid plant parameters:\n  " + "\n  ".join(broken))


@dataclass(frozen=True)
class ReferenceConfig:
    """The virtual unicycle of design §4. Which speeds apply depends on ``kind``:

    circle: v, omega (constant)       line: v
    figure8: v, omega0, period        (omega_r = omega0 sin(2 pi t / period))
    square: v, side, turn_rate        (straight sides at v, turns in place at turn_rate)
    """

    kind: str = "circle"
    x0: float = 0.0        # m
    y0: float = 0.0        # m
    theta0: float = 0.0    # rad
    v: float = 0.0         # m/s
    omega: float = 0.0     # rad/s
    omega0: float = 0.0    # rad/s
    period: float = 1.0    # s
    side: float = 1.0      # m
    turn_rate: float = 1.0  # rad/s


REFERENCE_KEYS = {
    "circle": ("v", "omega"),
    "line": ("v",),
    "figure8": ("v", "omega0", "period"),
    "square": ("v", "side", "turn_rate"),
}


def _reference_rules(ref: ReferenceConfig, dt):
    c = dt
    yield "reference.kind", ref.kind, ref.kind in REFERENCE_KEYS, f"kind is one of {sorted(REFERENCE_KEYS)}"
    for name in ("x0", "y0", "theta0", "v", "omega", "omega0"):
        val = getattr(ref, name)
        yield f"reference.{name}", val, bool(np.isfinite(c(val))), "finite"
    for name in ("period", "side", "turn_rate"):
        val = getattr(ref, name)
        yield f"reference.{name}", val, bool(c(val) > c(0)) and np.isfinite(c(val)), f"{name} > 0 and finite"
    yield "reference.v", ref.v, ref.kind != "square" or c(ref.v) > c(0), "v > 0 for a square"


def broken_rules(cfg: ControllerConfig, ref: ReferenceConfig | None = None, dtype=np.float64) -> list[tuple[str, str]]:
    """(parameter, message) of every broken rule, in the order the C core checks them."""
    with np.errstate(all="ignore"):     # the rules themselves meet nan, inf and overflow
        rules = list(_rules(cfg, dtype)) + (list(_reference_rules(ref, dtype)) if ref is not None else [])
        return [(p, f"{p} = {v!r} violates {rule}") for p, v, ok, rule in rules if not ok]


def validate_reference(ref: ReferenceConfig, dtype=np.float64) -> None:
    """Raise ConfigError listing every rule ``ref`` breaks, evaluated in ``dtype``."""
    with np.errstate(all="ignore"):
        broken = [f"{p} = {v!r} violates {rule}" for p, v, ok, rule in _reference_rules(ref, dtype) if not ok]
    if broken:
        raise ConfigError("invalid reference:\n  " + "\n  ".join(broken))


_RULE_OPS = {">": operator.gt, ">=": operator.ge, "<": operator.lt}


def check_rules(obj, rules=()) -> None:
    """Every number of dataclass ``obj`` finite, then its ``rules``: (field, op, bound,
    reason), the bound a number or another field's name. Raises ConfigError naming the
    field, its value and the rule (the models of sim/ call this from __post_init__)."""
    for f in fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, (int, float)) and not isinstance(v, bool) and not math.isfinite(v):
            raise ConfigError(f"{f.name} = {v!r} violates {f.name} finite")
    for name, op, bound, reason in rules:
        v = getattr(obj, name)
        limit = getattr(obj, bound) if isinstance(bound, str) else bound
        if not _RULE_OPS[op](v, limit):
            raise ConfigError(f"{name} = {v!r} violates {name} {op} {bound} ({reason})")
