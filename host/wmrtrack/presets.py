"""The controllers the project compares (design §10), as presets of the configuration:
the velocity law each runs and how a reader meets it (description, label, plot style).
The CLI's --controller, the report, its figures and the docs read them here."""

from __future__ import annotations

from dataclasses import dataclass, replace

from .config import ConfigError, ControllerConfig

#: dcl-bl's boundary layers (v in m/s, omega in rad/s), chosen by tools/choose_phi.py
#: (`make choose-phi`; README, "Controllers")
DCL_BL_PHI = (0.3, 0.25)


@dataclass(frozen=True)
class Preset:
    """A controller the project compares (design §10): the velocity law it runs (a
    velocity_loop choice), its ESO gain, the ISMC's boundary layers (phi_v, phi_omega) it
    sets (None where its law has none); and how a reader meets it: a one-line
    description (the CLI's help, the report, the docs), a label and a matplotlib colour
    and line style for the figures."""

    velocity_loop: str
    eso_gain: str
    phi: tuple[float, float] | None
    description: str
    label: str
    color: str
    linestyle: str


#: the controllers compared, by name
CONTROLLERS = {
    "dcl": Preset("dcl", "time-varying", (0.0, 0.0),
                  "the paper's double loop: TD, ESO with g(t) = (2/π) atan(εt), ISMC with k3 sign(s)",
                  "dcl (the paper)", "C0", "-"),
    "dcl-const-eso": Preset("dcl", "constant", (0.0, 0.0), "the paper's with the ESO gain g ≡ 1 (Remark 3)",
                            "dcl, g ≡ 1", "C2", "--"),
    "dcl-bl": Preset("dcl", "time-varying", DCL_BL_PHI,
                     "the paper's with k3 sat(s/φ) for k3 sign(s): a boundary layer, no chattering",
                     "dcl, boundary layer", "C1", "-."),
    "kin-pi": Preset("pi", "time-varying", None,
                     "the same outer loop with PI velocity loops (conditional integration), no TD or ESO",
                     "kinematic + PI", "C3", "-"),
    "kin-only": Preset("ideal", "time-varying", None,
                       "the outer loop alone with ideal velocity tracking (the plant's v, ω set to vK, ωK)",
                       "kinematic only", "C7", ":"),
}


def controllers_help() -> str:
    """Every preset and its description, for a command's --controller help."""
    return "; ".join(f"{name}: {p.description}" for name, p in CONTROLLERS.items())


def with_controller(cfg: ControllerConfig, name: str) -> ControllerConfig:
    """``cfg`` switched to one of the CONTROLLERS (gains unchanged but the boundary
    layers, which are part of what names an ISMC variant)."""
    if name not in CONTROLLERS:
        raise ConfigError(f"unknown controller {name!r}; expected one of {', '.join(CONTROLLERS)}")
    preset = CONTROLLERS[name]
    cfg = replace(cfg, velocity_loop=preset.velocity_loop, eso_gain=preset.eso_gain)
    if preset.phi is not None:
        cfg = replace(cfg, v=replace(cfg.v, phi=preset.phi[0]), omega=replace(cfg.omega, phi=preset.phi[1]))
    return cfg
