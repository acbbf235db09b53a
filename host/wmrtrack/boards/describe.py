"""A board's HELLO and HEARTBEAT as the lines a person reads (`wmrtrack hello`, a
capture's `info`)."""

from __future__ import annotations

from ..proto import codec
from ..proto.link import bits_named
from ..proto.messages import ENUMS, PROTO_VERSION, SCHEMA_HASH
from ..version import __version__, firmware_text


def hello_lines(h: codec.Message) -> list[str]:
    v = h.values
    cause = ENUMS["reset_cause"].get(v["reset_cause"] & 0x7F, str(v["reset_cause"] & 0x7F))
    if v["reset_cause"] & 0x80:
        cause += " (running on a fallback clock)"
    same = v["proto_version"] == PROTO_VERSION and v["schema_hash"] == SCHEMA_HASH
    fault = "none since boot"
    if v["fault_exception"]:
        e = v["fault_exception"]
        what = {2: "NMI", 3: "HardFault"}.get(e, f"IRQ {e - 16}" if e >= 16 else f"exception {e}")
        fault = f"{what} at pc={v['fault_pc']:08x} before the last reset"
    return [
        f"board            {v['board']}",
        f"firmware         version {firmware_text(v['fw_version'])}, protocol {v['proto_version']}, schema {v['schema_hash']:08x}"
        f" ({'same as this host' if same else f'this host: protocol {PROTO_VERSION}, schema {SCHEMA_HASH:08x}'}"
        f"{'' if firmware_text(v['fw_version']) == __version__ else f'; this host is wmrtrack {__version__}'})",
        f"period           {v['period_us']} us ({1e6 / v['period_us']:.0f} Hz)" if v["period_us"] else "period           ?",
        f"PWM              auto-reload {v['pwm_arr']} (compare 0..{v['pwm_arr'] + 1})",
        f"link             {v['baud']} baud" if v["baud"] else "link             no UART (a socket)",
        f"reset cause      {cause}",
        f"capabilities     {bits_named('capability', v['capabilities'], ', ')}",
        f"streams          input {ENUMS['input'].get(v['input'], v['input'])}, after each step "
        f"{ENUMS['step_results'].get(v['step_results'], v['step_results'])}, TELEMETRY every {v['telemetry_every']} periods, HEARTBEAT every "
        f"{v['heartbeat_every']}, link timeout {v['link_timeout_ms']} ms",
        f"missing          {bits_named('peripheral', v['missing'], ', ')}",
        f"last fault       {fault}",
        f"session          {v['session']:08x}",
    ]


def state_line(beat: codec.Message | None) -> str:
    """The state a HEARTBEAT reports: mode, fault, PWM, uptime, the link counters."""
    if beat is None:
        return "state            unknown (no HEARTBEAT within 1 s)"
    v = beat.values
    fault = f" ({ENUMS['fault'].get(v['fault'], v['fault'])})" if v["fault"] else ""
    return (f"state            {ENUMS['mode'].get(v['mode'], v['mode'])}{fault}, PWM {v['pwm_L']} / {v['pwm_R']}, "
            f"up {v['uptime_ms'] / 1000:.1f} s, overruns {v['overruns']}, rx lost {v['rx_dropped']}, "
            f"refused {v['rx_refused']}, signature refused {v['auth_refused']}")
