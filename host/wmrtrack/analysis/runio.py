"""Run files: the CSV, NPZ and MCAP forms of one robot's record.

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
strings) plus ``scenario`` and ``model``. The MCAP form (analysis/mcap_log.py) holds the
same columns on ``/wmrtrack/step``, beside the pose, reference and command as ROS 2
messages, for Foxglove and ``ros2 bag``; every form reads back to the same columns.
"""

from __future__ import annotations

import csv
import logging
import os
import zipfile
from pathlib import Path

import numpy as np

from ..golden.controller import ALL_FIELDS, INT_FIELDS, Fault, Mode
from ..sim.plant import STATE_FIELDS

#: files written, shown by `wmrtrack -v`
_log = logging.getLogger("wmrtrack.files")

COLUMNS = ("k", "t") + STATE_FIELDS + ALL_FIELDS
INTEGER_COLUMNS = ("k",) + tuple(f for f in INT_FIELDS if f not in ("mode", "fault"))
RUN_SUFFIXES = (".csv", ".npz", ".mcap")
MODE_NAMES = {int(m): m.name for m in Mode}
FAULT_NAMES = {int(f): f.label for f in Fault}


def blank_row() -> dict:
    """A row of the run file's columns, each of its type and zero (mode and fault as
    names): what the live channels are made from before a run's first step."""
    return {c: ("" if c in ("mode", "fault") else np.int64(0) if c in INTEGER_COLUMNS else 0.0) for c in COLUMNS}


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
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        w.writerows(zip(*(_cells(c, cols[c]) for c in COLUMNS)))


def write_npz(path: Path, cols: dict[str, np.ndarray], scenario: str, model: str) -> None:
    with open(path, "wb") as fh:
        np.savez_compressed(fh, scenario=np.array(scenario), model=np.array(model), **{c: cols[c] for c in COLUMNS})


def atomic_write(path: Path, write) -> None:
    """``write(tmp)`` to a temporary file beside ``path``, then rename it into place: a
    failed or interrupted write leaves no file that looks valid."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
        _log.info("wrote %s (%d bytes)", path, path.stat().st_size)
    finally:
        tmp.unlink(missing_ok=True)


def check_output_path(path: Path) -> Path:
    """A run file's path, checked before any run: its suffix names the format."""
    path = Path(path)
    if path.suffix not in RUN_SUFFIXES:
        raise RunFileError(f"{path}: output must end in {', '.join(RUN_SUFFIXES[:-1])} or {RUN_SUFFIXES[-1]}")
    return path


def read_run(path: Path) -> dict[str, np.ndarray]:
    """Columns of a CSV, NPZ or MCAP run file; mode and fault as strings, floats as float64."""
    path = Path(path)
    out = {".npz": _read_npz, ".mcap": _read_mcap}.get(path.suffix, _read_csv)(path)
    if len(out["k"]) == 0:
        raise RunFileError(f"{path}: holds no steps (a header only)")
    bad_k = np.flatnonzero(~np.isfinite(out["k_float"]) | (out["k_float"] != np.round(out["k_float"])))
    if bad_k.size:
        raise RunFileError(f"{path}: column k, row {bad_k[0] + 1}: {out['k_float'][bad_k[0]]!r} is not a step number")
    del out["k_float"]
    for c, names in (("mode", MODE_NAMES.values()), ("fault", FAULT_NAMES.values())):
        bad = sorted(set(out[c]) - set(names))
        if bad:
            raise RunFileError(f"{path}: column {c} has unknown value {bad[0]!r}")
    return out


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [c for c in COLUMNS if c not in z.files]
            if missing:
                raise RunFileError(f"{path}: missing columns {', '.join(missing)}")
            out = {c: (z[c].astype(str) if c in ("mode", "fault") else z[c].astype(float)) for c in COLUMNS}
    except RunFileError:
        raise
    except (OSError, EOFError, ValueError, zipfile.BadZipFile) as exc:
        raise RunFileError(f"{path}: not an NPZ run file ({exc})") from None
    return _typed(out)


def _read_mcap(path: Path) -> dict[str, np.ndarray]:
    from .mcap_log import McapFileError, read_table
    try:
        out = read_table(path, "/wmrtrack/step", COLUMNS)
    except (McapFileError, OSError) as exc:
        raise RunFileError(f"{exc}" if isinstance(exc, McapFileError) else f"{path}: {exc}") from None
    return _typed({c: (a if c in ("mode", "fault") else a.astype(float)) for c, a in out.items()})


def _typed(out: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Integer columns from their float values (the float k kept aside for the checks)."""
    out["k_float"] = out["k"]
    for c in INTEGER_COLUMNS:
        v = np.nan_to_num(out[c], nan=-1.0, posinf=-1.0, neginf=-1.0)
        out[c] = v.astype(np.int64)
    return out


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except UnicodeDecodeError as exc:
        raise RunFileError(f"{path}: not a CSV run file: not UTF-8 text (byte {exc.start})") from None
    except csv.Error as exc:
        raise RunFileError(f"{path}: not a CSV run file ({exc})") from None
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
    out = {c: (np.array(v, dtype=str) if c in ("mode", "fault") else np.array(v, float)) for c, v in cols.items()}
    return _typed(out)


def write_run(path: Path, cols: dict[str, np.ndarray], scenario: str, model: str, start_ns: int = 0) -> None:
    """Write a run file, atomically (CSV, NPZ or MCAP by the suffix; an MCAP file's
    stamps are t from ``start_ns``, ns since the Unix epoch)."""
    path = check_output_path(path)
    if path.suffix == ".csv":
        atomic_write(path, lambda tmp: write_csv(tmp, cols))
    elif path.suffix == ".mcap":
        from .mcap_log import write_run_mcap
        atomic_write(path, lambda tmp: write_run_mcap(tmp, cols, scenario, model, COLUMNS, start_ns))
    else:
        atomic_write(path, lambda tmp: write_npz(tmp, cols, scenario, model))

