"""Typed parameters of the controller, the rules they must obey and the limits they imply.

Every value is in SI units (design §2). ``validate_controller`` applies the rules of
design §6 and of the discrete step (§7) in the arithmetic of a numeric mode, so the
float32 golden model and the C core refuse exactly the same parameter sets.
A refused set raises :class:`ConfigError` naming each parameter, its value and the
rule it breaks.

The controller's dataclasses (ControllerConfig, ChannelGains, Safety, FrontEnd, Pwm,
ReferenceConfig), their defaults and their rules are generated from the parameter table
firmware/core/params.toml into params.py; this module is where they are used from.
"""

from __future__ import annotations

import math
import operator
from dataclasses import fields

import numpy as np

from . import config_rules
from .params import (CHOICES, RANGES, REFERENCE_KEYS, ChannelGains, ControllerConfig, FrontEnd, Pwm,
                     ReferenceConfig, Safety, controller_rules, reference_rules)


__all__ = ["EKF_HISTORY", "EKF_LIMITS", "ESTIMATORS", "GYRO_LSB_PER_DPS", "REFERENCE_KEYS", "SAFETY_LIMITS",
           "SATURATIONS", "TIMEOUT_LIMITS", "VELOCITY_LOOPS", "ChannelGains", "ConfigError", "ControllerConfig",
           "FrontEnd", "Pwm", "ReferenceConfig", "Safety", "broken_rules", "check_rules", "validate_controller",
           "validate_reference"]


class ConfigError(ValueError):
    """A parameter set, or a scenario file, that cannot be used."""


#: MPU-9150 gyro sensitivity, LSB per deg/s, by full-scale range (deg/s), datasheet values
GYRO_LSB_PER_DPS = {250: 131.0, 500: 65.5, 1000: 32.8, 2000: 16.4}


#: the velocity loops the controller offers (C: wmr_velocity_loop_t, in this order)
VELOCITY_LOOPS = CHOICES["velocity_loop"]

#: Upper bounds of the failsafes (design §9: no accepted configuration can switch one off):
#: (largest value, why), from params.toml's rules
SAFETY_LIMITS = {n: (RANGES[f"safety.{n}"].hi, RANGES[f"safety.{n}"].why)
                 for n in ("max_position_error", "max_v_error", "max_omega_error")}
TIMEOUT_LIMITS = {n: (RANGES[f"frontend.{n}"].hi, RANGES[f"frontend.{n}"].why)
                  for n in ("enc_timeout", "imu_timeout", "mag_timeout", "uwb_timeout", "uwb_max_age")}
#: periods of odometry displacement the EKF keeps to place a delayed fix (C: WMR_EKF_HISTORY)
EKF_HISTORY = config_rules.EKF_HISTORY
#: how a torque beyond tau_max is limited (C: wmr_saturation_t, in this order)
SATURATIONS = CHOICES["saturation"]
#: the pose estimators (C: wmr_estimator_t, in this order)
ESTIMATORS = CHOICES["frontend.estimator"]
#: upper bounds of the EKF's noise model and gate (params.toml: far beyond any sensor it is
#: for, and squares that stay well inside float32)
EKF_LIMITS = {n: RANGES[f"frontend.{n}"].hi for n in ("ekf_uwb_sd", "ekf_speed_sd", "ekf_gyro_sd", "ekf_bias_walk",
                                                     "ekf_gate", "ekf_pos0_sd", "ekf_theta0_sd", "ekf_bias0_sd")}


def validate_controller(cfg: ControllerConfig, dtype=np.float64) -> None:
    """Raise ConfigError listing every rule ``cfg`` breaks, evaluated in ``dtype``."""
    broken = [msg for _, msg in broken_rules(cfg, None, dtype)]
    if broken:
        raise ConfigError("invalid controller parameters:\n  " + "\n  ".join(broken))


def broken_rules(cfg: ControllerConfig, ref: ReferenceConfig | None = None, dtype=np.float64) -> list[tuple[str, str]]:
    """(parameter, message) of every broken rule, in the order the C core checks them."""
    with np.errstate(all="ignore"):     # the rules themselves meet nan, inf and overflow
        rules = list(controller_rules(cfg, dtype)) + (list(reference_rules(ref, dtype)) if ref is not None else [])
        return [(p, f"{p} = {v!r} violates {rule}") for p, v, ok, rule in rules if not ok]


def validate_reference(ref: ReferenceConfig, dtype=np.float64) -> None:
    """Raise ConfigError listing every rule ``ref`` breaks, evaluated in ``dtype``."""
    with np.errstate(all="ignore"):
        broken = [f"{p} = {v!r} violates {rule}" for p, v, ok, rule in reference_rules(ref, dtype) if not ok]
    if broken:
        raise ConfigError("invalid reference:\n  " + "\n  ".join(broken))


_RULE_OPS = {">": operator.gt, ">=": operator.ge, "<": operator.lt, "<=": operator.le}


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
