"""A hypothesis strategy for the whole accepted space of the configuration: every
parameter with a range (params.RANGES, from params.toml's rules) drawn across all of it,
log-uniformly where it spans decades (a range from 0: its ends, and the six decades below
its top), its ends included, every choice drawn, and the
rules that couple parameters (the TD's and ESO's forward-Euler bounds, Theorem 3, the
boundary layer, the EKF's history) met by drawing the dependent value inside what the
others leave. The tests that use it assert the rules accept what it draws, so a strategy
that strayed outside would fail them rather than test less."""

import math
from dataclasses import replace

import numpy as np
from hypothesis import strategies as st

from wmrtrack.config import EKF_HISTORY
from wmrtrack.params import CHOICES, PARAMS, RANGES

F32 = np.float32


def _f32_inside(x: float, lo: float, hi: float) -> float:
    """x rounded to float32 and kept within [f32(lo), f32(hi)], the ends as the C core compares them."""
    return float(min(max(F32(x), F32(lo)), F32(hi)))


@st.composite
def within(draw, name: str, lo: float | None = None, hi: float | None = None):
    """A value of the parameter ``name`` in its range, narrowed to [lo, hi] where given."""
    r = RANGES[name]
    lo = r.lo if lo is None else max(lo, r.lo)
    hi = r.hi if hi is None else min(hi, r.hi)
    if PARAMS[name].type == "u32":
        return draw(st.integers(int(lo) + int(r.lo_open), int(hi) - int(r.hi_open)))
    if r.lo_open:
        lo = float(np.nextafter(F32(lo), F32(np.inf)))
    if r.hi_open:
        hi = float(np.nextafter(F32(hi), F32(-np.inf)))
    ends = st.sampled_from([lo, hi])
    bottom = lo if r.lo > 0 else hi * 1e-6         # from 0: its ends, and six decades below the top
    if bottom > 0 and hi / bottom > 100:           # decades: log-uniform
        body = st.floats(math.log10(bottom), math.log10(hi)).map(lambda e: 10.0 ** e)
    else:
        body = st.floats(lo, hi)
    return _f32_inside(draw(st.one_of(ends, body, body, body)), lo, hi)


@st.composite
def channel(draw, base, ch: str, Ts: float):
    """One velocity channel's gains, with the couplings its rules state."""
    n = f"{ch}."
    g = {k: draw(within(n + k)) for k in ("eps", "b0", "k1", "k2", "k3", "sigma", "rho", "kp", "ki")}
    g["R"] = draw(within(n + "R", hi=0.999 / Ts))                          # R Ts < 1
    g["alpha1"] = draw(within(n + "alpha1", hi=min(1.999 / Ts, math.sqrt(RANGES[n + "alpha2"].hi / 0.76))))
    g["alpha2"] = draw(within(n + "alpha2", lo=0.76 * g["alpha1"] ** 2))    # Theorem 3: > 0.75 alpha1^2
    # the boundary layer: (k2 + k1 / sigma^(1 - rho) + k3 / phi) Ts < 2, or phi = 0
    room = 2.0 / Ts - g["k2"] - g["k1"] / g["sigma"] ** (1.0 - g["rho"])
    least = 1.01 * g["k3"] / room if room > 0 else math.inf
    if least <= RANGES[n + "phi"].hi and draw(st.booleans()):
        g["phi"] = draw(within(n + "phi", lo=least))
    else:
        g["phi"] = 0.0
    return replace(base, **g)


@st.composite
def accepted_configs(draw, cfg, ref, keep_pose: bool = False):
    """A (ControllerConfig, ReferenceConfig) from anywhere the rules accept, built on the
    scenario's ``cfg`` and ``ref`` (their anchors and pwm.arr kept: the sensor frames the
    tests feed are a standing robot's among those anchors); ``keep_pose``: the
    reference and the estimate start at ``ref``'s and ``cfg``'s poses, near the robot,
    rather than anywhere."""
    Ts = draw(within("Ts"))
    top = {k: draw(within(k)) for k in ("kx", "ky", "ktheta", "emf_duty")}
    top["tau_max"] = draw(st.one_of(st.just(math.inf), within("tau_max")))
    for k in ("eso_gain", "velocity_loop", "saturation"):
        top[k] = draw(st.sampled_from(CHOICES[k]))
    fe_names = [n.removeprefix("frontend.") for n in RANGES if n.startswith("frontend.")
                and not (keep_pose and n in ("frontend.x0", "frontend.y0", "frontend.theta0"))]
    fe = {k: draw(within("frontend." + k)) for k in fe_names}
    fe["estimator"] = draw(st.sampled_from(CHOICES["frontend.estimator"]))
    fe["ekf_start"] = draw(st.sampled_from(CHOICES["frontend.ekf_start"]))
    fe["ekf_reinit_after"] = draw(st.integers(0, 1000))
    fe["odometry"] = True if fe["estimator"] == "ekf" else draw(st.booleans())
    fe["gyro_full_scale"] = draw(st.sampled_from([250, 500, 1000, 2000]))
    fe["enc_sign_L"], fe["enc_sign_R"] = draw(st.sampled_from([-1, 1])), draw(st.sampled_from([-1, 1]))
    if fe["estimator"] == "ekf":                   # whole_steps(uwb_max_age / Ts) <= EKF_HISTORY - 1
        fe["uwb_max_age"] = draw(within("frontend.uwb_max_age", hi=(EKF_HISTORY - 1.5) * Ts))
    safety = {k: draw(within("safety." + k)) for k in ("max_position_error", "max_v_error", "max_omega_error")}
    out = replace(cfg, Ts=Ts, **top, v=draw(channel(cfg.v, "v", Ts)), omega=draw(channel(cfg.omega, "omega", Ts)),
                  frontend=replace(cfg.frontend, **fe), safety=replace(cfg.safety, **safety))
    kind = draw(st.sampled_from(CHOICES["reference.kind"]))
    keys = ("v", "omega", "omega0", "period", "side", "turn_rate") + (() if keep_pose else ("x0", "y0", "theta0"))
    speeds = {k: draw(within("reference." + k)) for k in keys}
    if kind == "square":
        speeds["v"] = draw(within("reference.v", lo=1e-3))                 # the sides divide by it
    return out, replace(ref, kind=kind, **speeds)
