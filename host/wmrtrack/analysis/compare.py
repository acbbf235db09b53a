"""Bit-for-bit comparison of runs: the first step and field where two records differ.

Values are compared as bit patterns (float32 as uint32, float64 as uint64), so +0 and
-0 differ, equal NaNs match and nothing is rounded away. Fields are checked in the
order given (the CSV order), steps in time order: the report names the first step,
then the first field at that step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Mismatch:
    step: int
    field: str
    robot: int
    a: object
    b: object

    def __str__(self) -> str:
        def show(v):
            v = np.asarray(v)
            if v.dtype.kind == "f":
                bits = v.view(np.uint32 if v.dtype == np.float32 else np.uint64)
                return f"{float(v)!r} (0x{int(bits):0{v.dtype.itemsize * 2}x})"
            return repr(v.item())
        return f"first mismatch at step {self.step}, field {self.field}, robot {self.robot}: {show(self.a)} != {show(self.b)}"


def bits(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    if a.dtype.kind == "f":
        return a.view({2: np.uint16, 4: np.uint32, 8: np.uint64}[a.dtype.itemsize])
    return a


def rows_as_columns(rows: list[dict[str, np.ndarray]], fields) -> dict[str, np.ndarray]:
    """Per-step rows (each field an array of one value per robot) as columns of shape
    (steps, robots), as np.stack makes them, in half its time (one concatenation)."""
    return {f: np.concatenate([r[f] for r in rows]).reshape(len(rows), -1) for f in fields}


def first_mismatch(a: dict[str, np.ndarray], b: dict[str, np.ndarray], fields) -> Mismatch | None:
    """First (step, field) where columns of ``a`` and ``b`` (shape (steps,) or (steps, N))
    differ in dtype or bits; None when identical."""
    best = None
    for name in fields:
        x, y = np.asarray(a[name]), np.asarray(b[name])
        if x.dtype != y.dtype or x.shape != y.shape:
            raise ValueError(f"field {name}: {x.dtype}{x.shape} vs {y.dtype}{y.shape} cannot be compared bit for bit")
        diff = bits(x) != bits(y)
        if diff.ndim == 1:
            diff = diff[:, None]
        rows = np.flatnonzero(diff.any(axis=1))
        if rows.size and (best is None or rows[0] < best[0]):
            k = int(rows[0])
            i = int(np.flatnonzero(diff[k])[0])
            xv = x[k] if x.ndim == 1 else x[k, i]
            yv = y[k] if y.ndim == 1 else y[k, i]
            best = (k, Mismatch(k, name, i, xv, yv))
    return None if best is None else best[1]
