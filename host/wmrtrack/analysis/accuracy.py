"""The float32 functions of the golden model (and so of the C core, which mirrors them
bit for bit) against a correctly rounded reference, in ulps, over the ranges the
controller uses them on: the table `wmrtrack bench` prints and tests/test_numerics.py
holds.

The reference is numpy's float64 function of the same float32 input: its error (under
one float64 ulp) is 2^-29 of a float32 ulp, so it stands in for the correctly rounded
value. An error in ulps is |approx - exact| / ulp(exact), ulp(y) the gap between the
float32 values around |y|; where the result crosses zero (sin near 0) the ulp is that
of the function's scale at the range's end instead (an absolute error measured in the
ulps of the values the caller mostly sees), said in the row.
"""

from __future__ import annotations

import numpy as np

from .. import numerics as nm

F = np.float32


def _ulp(y: np.ndarray) -> np.ndarray:
    """The float32 ulp at |y| (the gap to the next float32 above)."""
    a = np.abs(y).astype(F)
    return (np.nextafter(a, F(np.inf)) - a).astype(float)


def _row(name, used_on, approx, exact, floor=0.0):
    ulp = np.maximum(_ulp(exact), floor)
    e = np.abs(approx.astype(float) - exact) / ulp
    return name, used_on, float(e.max())


def ulp_table(points: int = 1_000_001) -> list[tuple[str, str, float]]:
    """(function, range it is used on, maximum error in ulps)."""
    rows = []
    x = np.linspace(-float(nm.PI_F) - np.pi / 2, float(nm.PI_F) + np.pi / 2, points).astype(F)
    s, c = nm.sincos_f32(x)
    xd = x.astype(float)
    one_ulp = float(_ulp(np.array([1.0]))[0])
    rows.append(_row("sin", "|x| <= 3 pi/2 (a heading plus half a step's turn); below |y| = 2^-5 in ulps of 2^-5",
                     s, np.sin(xd), floor=one_ulp / 32))
    rows.append(_row("cos", "|x| <= 3 pi/2; below |y| = 2^-5 in ulps of 2^-5", c, np.cos(xd), floor=one_ulp / 32))
    t = np.concatenate([np.linspace(0.0, 50.0, points), 10.0 ** np.linspace(-6, 6, points // 4)]).astype(F)
    rows.append(_row("atan", "0 <= x (the ESO gain's eps t), to 1e6", nm.atan_f32(t), np.arctan(t.astype(float))))
    th = np.linspace(-np.pi, np.pi, points)
    y2, x2 = np.sin(th).astype(F), np.cos(th).astype(F)
    rows.append(_row("atan2", "every direction (the magnetometer's heading); below |y| = 2^-5 in ulps of 2^-5", nm.atan2_f32(y2, x2),
                     np.arctan2(y2.astype(float), x2.astype(float)), floor=float(_ulp(np.array([1.0]))[0]) / 32))
    b = (F(10.0) ** np.linspace(-6, 3, points // 4).astype(F)).astype(F)
    for p in (0.3, 0.7, 0.9):
        rows.append(_row(f"pow(x, {p})", "1e-6 <= x <= 1e3 (fal of an error beyond sigma)", nm.pow_f32(b, F(p)),
                         np.power(b.astype(float), float(F(p)))))
    rows.append(_row("pow(x, 0.5)", "sqrt: correctly rounded", nm.pow_f32(b, F(0.5)),
                     np.sqrt(b.astype(float))))
    a = np.linspace(-float(nm.THETA_DOMAIN), float(nm.THETA_DOMAIN), points).astype(F)
    ref = np.remainder(a.astype(float) + np.pi, 2 * np.pi) - np.pi
    keep = np.abs(np.abs(ref) - np.pi) > 1e-5           # not where (-pi, pi] cuts
    rows.append(_row("wrap", f"|a| <= {float(nm.THETA_DOMAIN):g} (a measured heading); below |y| = pi/4 in ulps of pi/4",
                     nm.wrap_f32(a)[keep], ref[keep], floor=float(_ulp(np.array([np.pi / 4]))[0])))
    a = np.linspace(-float(nm.TWO_PI_F), float(nm.TWO_PI_F), points).astype(F)
    ref = np.remainder(a.astype(float) + np.pi, 2 * np.pi) - np.pi
    keep = np.abs(np.abs(ref) - np.pi) > 1e-5
    rows.append(_row("wrap_near", "|a| <= 2 pi (differences, steps of wrapped angles); below |y| = pi/4 in ulps of pi/4",
                     nm.wrap_near_f32(a)[keep], ref[keep], floor=float(_ulp(np.array([np.pi / 4]))[0])))
    return rows


def format_ulp_table(rows) -> str:
    w = max(len(r[0]) for r in rows)
    lines = [f"{'function':{w}s}  {'max ulp':>8s}  range (reference: float64, correctly rounded to float32)"]
    lines += [f"{name:{w}s}  {e:8.2f}  {used}" for name, used, e in rows]
    return "\n".join(lines)
