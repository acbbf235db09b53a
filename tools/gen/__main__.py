"""Generate the files that must not drift from their single source (`make gen`;
`python tools/gen --check` regenerates in memory and fails naming every stale file,
`make check-gen`).

- ``firmware/core/wmr_constants.h`` from the float32 constants of the golden model:
  every module-level float32 constant of ``wmrtrack.numerics`` whose name is in
  capitals becomes ``#define WMR_<NAME>`` as an exact hexadecimal float literal, so the
  C core uses the very bits the golden model uses (a decimal literal could round
  differently).
- ``firmware/core/wmr_params.[ch]`` and ``host/wmrtrack/params.py`` from the parameter
  table ``firmware/core/params.toml``: the parameter enum and names, the defaults, the
  rules in their order in both languages, and the filling of a wmr_config_t.
- ``firmware/proto/wmr_msgs.[ch]`` and ``host/wmrtrack/proto/messages.py`` from the
  protocol schema ``firmware/proto/messages.toml`` (the parameter messages' fields from
  the parameter table): per message its id, packed little-endian layout, CRC seed
  (CRC-32C of its signature), C struct with pack/unpack and the mapping to the core's
  structs, and the Python tables the host codec uses.
- ``bindings/wmr_cdef.h``, the cffi cdef, from the C headers: without comments,
  preprocessor lines and their ``__cplusplus`` blocks.
- ``firmware/app/wmr_version.h``: the firmware's version in HELLO, the package's
  (``wmrtrack.version``), packed into 16 bits.
- ``firmware/proto/wmr_crc32c_table.h``: the slice-by-4 tables of CRC-32C (reflected
  polynomial 0x82F63B78), computed here bit by bit from the polynomial.

parse.py reads and checks the sources; gen_c.py and gen_python.py render.
"""

from __future__ import annotations

import argparse
import sys

import gen_c
import gen_python
from parse import ROOT

OUTPUTS = {
    ROOT / "firmware" / "core" / "wmr_constants.h": gen_c.render_constants,
    ROOT / "firmware" / "core" / "wmr_params.h": gen_c.render_params_h,
    ROOT / "firmware" / "core" / "wmr_params.c": gen_c.render_params_c,
    ROOT / "firmware" / "proto" / "wmr_msgs.h": gen_c.render_msgs_h,
    ROOT / "firmware" / "proto" / "wmr_msgs.c": gen_c.render_msgs_c,
    ROOT / "firmware" / "proto" / "wmr_crc32c_table.h": gen_c.render_crc_table,
    ROOT / "firmware" / "app" / "wmr_version.h": gen_c.render_version,
    ROOT / "bindings" / "wmr_cdef.h": gen_c.render_cdef,
    ROOT / "host" / "wmrtrack" / "params.py": gen_python.render_params_py,
    ROOT / "host" / "wmrtrack" / "proto" / "messages.py": gen_python.render_msgs_py,
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true", help="fail if a committed file is stale")
    args = ap.parse_args()
    stale = []
    for path, render in OUTPUTS.items():
        text = render()
        rel = path.relative_to(ROOT)
        if args.check:
            if not path.exists() or path.read_text() != text:
                stale.append(str(rel))
        else:
            path.write_text(text)
            print(f"wrote {rel}")
    if stale:
        print(f"stale generated files: {', '.join(stale)}: run `make gen`", file=sys.stderr)
        return 1
    if args.check:
        print("generated files are up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
