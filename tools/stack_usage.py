#!/usr/bin/env python3
"""Worst-case stack of the firmware: the frames that -fstack-usage reports (.su files),
summed along the deepest path of the call graph read from the image's disassembly.

    tools/stack_usage.py build/firmware/wmrtrack.elf build/firmware/obj [--json]

Roots: reset_handler (the main loop) and every interrupt handler. Interrupts share one
priority here, so they do not nest: worst case = main path + the deepest handler + the
exception frame with FPU state (26 words, 104 bytes). A function without a .su entry
(newlib's memcpy/memset) counts as LIB_FRAME bytes; recursion or a dynamic frame makes
the result unbounded, and the tool says so and exits 1.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from pathlib import Path

LIB_FRAME = 32
EXCEPTION_FRAME = 104
ROOTS_ISR = ("systick_handler", "usart1_irq_handler", "usart2_irq_handler", "hard_fault_handler")


def norm(name: str) -> str:
    return re.sub(r"\.\d+$", "", name)


def frames(obj_dir: Path) -> tuple[dict[str, int], list[str]]:
    out, dynamic = {}, []
    for su in obj_dir.rglob("*.su"):
        for line in su.read_text().splitlines():
            where, size, kind = line.rsplit("\t", 2)
            name = norm(where.rsplit(":", 1)[1])
            out[name] = max(out.get(name, 0), int(size))
            if "dynamic" in kind and "bounded" not in kind:
                dynamic.append(name)
    return out, dynamic


def call_graph(elf: Path) -> dict[str, set[str]]:
    text = subprocess.run(["arm-none-eabi-objdump", "-d", str(elf)], capture_output=True, text=True,
                          check=True).stdout
    graph: dict[str, set[str]] = {}
    current = None
    for line in text.splitlines():
        m = re.match(r"^[0-9a-f]+ <([^>]+)>:$", line)
        if m:
            current = norm(m.group(1))
            graph.setdefault(current, set())
            continue
        m = re.search(r"\s(bl|b\.w|b)\s+[0-9a-f]+ <([^>+]+)>$", line)
        if m and current is not None and norm(m.group(2)) != current:
            graph[current].add(norm(m.group(2)))
    return graph


def deepest(root: str, graph, size, stack=()) -> tuple[int, list[str]]:
    if root in stack:
        raise RecursionError(" -> ".join(stack + (root,)))
    own = size.get(root, LIB_FRAME if root not in graph or not graph[root] else 0)
    best, path = 0, []
    for callee in graph.get(root, ()):
        d, p = deepest(callee, graph, size, stack + (root,))
        if d > best:
            best, path = d, p
    return own + best, [root] + path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("elf")
    ap.add_argument("obj_dir")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    size, dynamic = frames(Path(args.obj_dir))
    graph = call_graph(Path(args.elf))
    if dynamic:
        print(f"unbounded: dynamic stack frames in {', '.join(sorted(dynamic))}")
        return 1
    try:
        main_depth, main_path = deepest("reset_handler", graph, size)
        isr = [(deepest(r, graph, size), r) for r in ROOTS_ISR if r in graph]
    except RecursionError as exc:
        print(f"unbounded: recursion {exc}")
        return 1
    (isr_depth, isr_path), isr_root = max(isr) if isr else ((0, []), "")
    worst = main_depth + isr_depth + EXCEPTION_FRAME
    result = {"worst_case_bytes": worst, "main_bytes": main_depth, "main_path": main_path,
              "interrupt_bytes": isr_depth, "interrupt_path": isr_path, "exception_frame": EXCEPTION_FRAME}
    if args.json:
        print(json.dumps(result))
    else:
        print(f"worst-case stack {worst} bytes = main {main_depth} ({' > '.join(main_path)})"
              f" + interrupt {isr_depth} ({' > '.join(isr_path)}) + exception frame {EXCEPTION_FRAME}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
