"""Run files: the CSV and NPZ forms of one robot's record.

CSV columns (header exactly)::

    k,t,x,y,theta,v,omega,xr,yr,thetar,xe,ye,thetae,ex,ey,vK,omegaK,tauL,tauR,
    dutyL,dutyR,mode,fault,v_z1,v_z2,v_yhat,v_dhat,v_I,v_s,v_e,v_e1,v_u,
    w_z1,w_z2,w_yhat,w_dhat,w_I,w_s,w_e,w_e1,w_u,
    meas_x,meas_y,meas_theta,meas_v,meas_omega,gyro_rate,uwb_x,uwb_y,sensor_flags,
    pwmL,pwmR,dirL,dirR

Row k holds the plant state at t_k (what step k measured) and everything step k
computed. Floats are written with ``repr`` of their float64 value, so a float32 value
reads back bit for bit. ``mode`` is IDLE, RUN or FAULT; ``fault`` names the reason
(empty when none). The NPZ form holds the same columns as arrays (mode and fault as
strings) plus ``scenario`` and ``model``.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from ..golden.controller import ALL_FIELDS, INT_FIELDS, Fault, Mode
from ..sim.plant import STATE_FIELDS

COLUMNS = ("k", "t") + STATE_FIELDS + ALL_FIELDS
INTEGER_COLUMNS = ("k",) + tuple(f for f in INT_FIELDS if f not in ("mode", "fault"))
MODE_NAMES = {int(m): m.name for m in Mode}
FAULT_NAMES = {int(f): f.label for f in Fault}


class RunFileError(ValueError):
    """A run file that cannot be read; the message names the file, row and column."""


def with_mode_names(cols: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The columns with mode and fault as their names (IDLE/RUN/FAULT, fault labels)."""
    out = dict(cols)
    out["mode"] = np.array([MODE_NAMES[int(m)] for m in cols["mode"]])
    out["fault"] = np.array([FAULT_NAMES[int(f)] for f in cols["fault"]])
    return out


def _cells(name: str, a: np.ndarray) -> list[str]:
    if name in ("mode", "fault"):
        return a.tolist()
    if name in INTEGER_COLUMNS:
        return [str(int(v)) for v in a]
    return [repr(float(v)) for v in a]


def write_csv(path: Path, cols: dict[str, np.ndarray]) -> None:
    """Write one robot's columns (1-d arrays, mode and fault as names)."""
    text = cols
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        w.writerows(zip(*(_cells(c, text[c]) for c in COLUMNS)))


def write_npz(path: Path, cols: dict[str, np.ndarray], scenario: str, model: str) -> None:
    text = cols
    np.savez_compressed(path, scenario=np.array(scenario), model=np.array(model),
                        **{c: text[c] for c in COLUMNS})


def read_run(path: Path) -> dict[str, np.ndarray]:
    """Columns of a CSV or NPZ run file; mode and fault as strings, floats as float64."""
    path = Path(path)
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            missing = [c for c in COLUMNS if c not in z.files]
            if missing:
                raise RunFileError(f"{path}: missing columns {', '.join(missing)}")
            return {c: (z[c].astype(str) if c in ("mode", "fault") else
                        z[c].astype(np.int64) if c in INTEGER_COLUMNS else z[c].astype(float)) for c in COLUMNS}
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows or tuple(rows[0]) != COLUMNS:
        got = ",".join(rows[0]) if rows else "(empty file)"
        raise RunFileError(f"{path}: header is not the run-file header; got {got[:120]}")
    cols: dict[str, list] = {c: [] for c in COLUMNS}
    for i, row in enumerate(rows[1:], start=2):
        if len(row) != len(COLUMNS):
            raise RunFileError(f"{path}: line {i} has {len(row)} fields, expected {len(COLUMNS)}")
        for c, v in zip(COLUMNS, row):
            if c in ("mode", "fault"):
                cols[c].append(v)
            else:
                try:
                    cols[c].append(float(v))
                except ValueError:
                    raise RunFileError(f"{path}: line {i} column {c}: {v!r} is not a number") from None
    out = {c: (np.array(v, dtype=str) if c in ("mode", "fault") else
               np.array(v, float).astype(np.int64) if c in INTEGER_COLUMNS else np.array(v, float))
           for c, v in cols.items()}
    bad = sorted(set(out["mode"]) - set(MODE_NAMES.values()))
    if bad:
        raise RunFileError(f"{path}: column mode has unknown value {bad[0]!r}")
    return out


def write_run(path: Path, cols: dict[str, np.ndarray], scenario: str, model: str) -> None:
    path = Path(path)
    if path.suffix == ".csv":
        write_csv(path, cols)
    elif path.suffix == ".npz":
        write_npz(path, cols, scenario, model)
    else:
        raise RunFileError(f"{path}: output must end in .csv or .npz")

