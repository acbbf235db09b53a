"""The bit patterns of everything the controller computes, to hold a refactoring to
"behaviour unchanged": for every shipped scenario x every controller preset x the
float32 golden model and the C core, a SHA-256 of each run column's bytes (at full
duration, the C plant stepping the robot: the same plant for both fingerprints); the
bytes of wmr_config_default; the protocol's schema hash.

    python tools/fingerprint.py --out build/before.json            # on the old tree
    python tools/fingerprint.py --out build/after.json --compare build/before.json

``--compare`` names every run and column whose bits differ (exit 1), or says how many
columns agree. Two processes run the scenarios (``--jobs``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np


def run_digests(job: tuple[str, str, str]) -> tuple[str, dict[str, str]]:
    from wmrtrack.presets import with_controller
    from wmrtrack.harness.closed_loop import run
    from wmrtrack.scenario import load_scenario
    scenario, controller, model = job
    sc = load_scenario(scenario)
    sc = replace(sc, controller=with_controller(sc.controller, controller))
    rec = run(sc, model, plant_backend="c")
    digests = {name: hashlib.sha256(np.ascontiguousarray(col).tobytes()).hexdigest()[:16]
               for name, col in sorted(rec.columns.items())}
    return "/".join(job), digests


def fingerprint(jobs: int) -> dict:
    from wmrtrack import sil
    from wmrtrack.presets import CONTROLLERS
    from wmrtrack.proto.messages import SCHEMA_HASH
    from wmrtrack.scenario import list_scenarios
    lib = sil.load()
    cfg = lib.ffi.new("wmr_config_t *")
    lib.lib.wmr_config_default(cfg)
    work = [(sc.name, c, m) for sc in list_scenarios() for c in CONTROLLERS for m in ("f32", "c")]
    with ProcessPoolExecutor(jobs) as ex:
        runs = dict(ex.map(run_digests, work))
    return {"schema_hash": f"{SCHEMA_HASH:08x}",
            "wmr_config_default": bytes(lib.ffi.buffer(cfg)).hex(),
            "runs": runs}


def differences(a: dict, b: dict) -> list[str]:
    out = [f"{key}: {a[key]} -> {b[key]}" for key in ("schema_hash", "wmr_config_default") if a[key] != b[key]]
    for run in sorted(set(a["runs"]) | set(b["runs"])):
        ca, cb = a["runs"].get(run), b["runs"].get(run)
        if ca is None or cb is None:
            out.append(f"{run}: only in the {'second' if ca is None else 'first'}")
            continue
        out += [f"{run}: column {c} differs" for c in sorted(set(ca) | set(cb)) if ca.get(c) != cb.get(c)]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--compare", type=Path, help="a fingerprint to compare with")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    fp = fingerprint(args.jobs)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(fp, indent=1, sort_keys=True) + "\n")
    columns = sum(len(c) for c in fp["runs"].values())
    print(f"{args.out}: {len(fp['runs'])} runs, {columns} columns")
    if args.compare is None:
        return 0
    diff = differences(json.loads(args.compare.read_text()), fp)
    for line in diff:
        print(line)
    print(f"against {args.compare}: " + (f"{len(diff)} differences" if diff else
                                          f"every column of {len(fp['runs'])} runs, the default configuration's "
                                          f"bytes and the schema hash identical"))
    return 1 if diff else 0


if __name__ == "__main__":
    sys.exit(main())
