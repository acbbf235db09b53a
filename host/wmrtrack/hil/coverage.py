"""Which source lines of the image the virtual HIL executed: the engine marks every
halfword of flash an instruction ran from (host/csrc/hil_cpu.c), the ELF's DWARF line
table maps addresses to lines (pyelftools), and a line counts as executed when one of
its instructions ran. Executable lines are those the line table gives an address.

Collection: with ``$WMRTRACK_HIL_COVERAGE`` set to a file name, every machine made in
the process ORs its marks at exit into that name with its image's digest appended
(`.<16 hex digits>`: a test's own image, another board's, keeps its marks apart) under
a lock, as the CLI's subprocesses add theirs;
tests/conftest.py sets it for the suite, and `make hil-coverage` (part of `make test`)
reports on it: per file of firmware/boards/ and firmware/app/, and every line never
executed with why (``firmware/boards/hil-coverage.toml`` says why for the lines the HIL
cannot reach; a line with no reason is reported as such).
"""

from __future__ import annotations

import atexit
import os
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .image import Image

COVERAGE_ENV = "WMRTRACK_HIL_COVERAGE"
FLASH_BASE = 0x0800_0000

_runs: dict[str, list[bytearray]] = {}          # image digest -> its machines' marks


def marks_file(base: Path, digest: str) -> Path:
    """Where the marks of the image with ``digest`` are kept."""
    return base.with_name(f"{base.name}.{digest[:16]}")


def collect(executed: bytearray, digest: str) -> None:
    """Keep a machine's marks for the exit-time write (only with $WMRTRACK_HIL_COVERAGE)."""
    if os.environ.get(COVERAGE_ENV):
        if not _runs:
            atexit.register(_write)
        _runs.setdefault(digest, []).append(executed)


def _write() -> None:
    base = Path(os.environ[COVERAGE_ENV])
    base.parent.mkdir(parents=True, exist_ok=True)
    for digest, runs in _runs.items():
        _merge(marks_file(base, digest), runs)


def _merge(path: Path, runs: list[bytearray]) -> None:
    import fcntl
    union = bytearray(len(runs[0]))
    for marks in runs:
        union = _or(union, marks)
    with open(path.with_suffix(path.suffix + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if path.exists() and path.stat().st_size == len(union):
            union = _or(union, bytearray(path.read_bytes()))
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_bytes(union)
        os.replace(tmp, path)


def _or(a: bytearray, b: bytearray) -> bytearray:
    return bytearray((int.from_bytes(a, "little") | int.from_bytes(b, "little")).to_bytes(len(a), "little"))


@dataclass
class FileCoverage:
    path: str
    lines: dict[int, bool] = field(default_factory=dict)      # executable line -> executed

    @property
    def executed(self) -> int:
        return sum(self.lines.values())

    @property
    def total(self) -> int:
        return len(self.lines)


def line_table(elf_path: Path, roots: tuple[str, ...]) -> dict[str, dict[int, list[int]]]:
    """source file (repository-relative) -> line -> the addresses of its instructions,
    for the files under ``roots``."""
    from elftools.elf.elffile import ELFFile
    out: dict[str, dict[int, list[int]]] = {}
    with open(elf_path, "rb") as fh:
        elf = ELFFile(fh)
        dwarf = elf.get_dwarf_info()
        for cu in dwarf.iter_CUs():
            lp = dwarf.line_program_for_CU(cu)
            if lp is None:
                continue
            comp_dir = cu.get_top_DIE().attributes.get("DW_AT_comp_dir")
            comp_dir = comp_dir.value.decode() if comp_dir else ""
            header = lp.header
            dirs = [d.decode() if isinstance(d, bytes) else d for d in header["include_directory"]]
            files = header["file_entry"]
            version = header["version"]
            entries = [e for e in lp.get_entries() if e.state is not None]
            for a, b in zip(entries, entries[1:]):
                st = a.state
                if st.end_sequence or not st.line:
                    continue
                fe = files[st.file - (0 if version >= 5 else 1)]
                name = fe.name.decode() if isinstance(fe.name, bytes) else fe.name
                d = dirs[fe.dir_index - (0 if version >= 5 else 1)] if fe.dir_index > 0 or version >= 5 else comp_dir
                full = os.path.normpath(os.path.join(comp_dir, d, name))
                rel = _relative(full, roots)
                if rel is None:
                    continue
                end = b.state.address if not a.state.end_sequence else st.address
                addrs = out.setdefault(rel, {}).setdefault(st.line, [])
                addrs.extend(range(st.address, max(end, st.address + 2), 2))
    return out


def _relative(full: str, roots: tuple[str, ...]) -> str | None:
    norm = full.replace(os.sep, "/")
    for root in roots:
        i = norm.find("/" + root)
        if i >= 0:
            return norm[i + 1:]
        if norm.startswith(root):
            return norm
    return None


def coverage(elf_path: Path, executed: bytes, roots=("firmware/boards/", "firmware/app/")) -> list[FileCoverage]:
    table = line_table(elf_path, roots)
    result = []
    for path in sorted(table):
        if "/fuzz/" in path:
            continue
        fc = FileCoverage(path)
        for line, addrs in sorted(table[path].items()):
            fc.lines[line] = any(0 <= a - FLASH_BASE < 2 * len(executed) and executed[(a - FLASH_BASE) >> 1]
                                 for a in addrs)
        result.append(fc)
    return result


def reasons(path: Path) -> dict[str, list[dict]]:
    """firmware/boards/hil-coverage.toml: per source file, the lines the HIL cannot reach
    and why, each found by a piece of its text (line numbers move) and, where that is not
    unique, a piece of one of the six lines before it (``after``); an entry without
    ``text`` is the file's reason for its other lines."""
    if not path.exists():
        return {}
    data = tomllib.loads(path.read_text())
    out: dict[str, list[dict]] = {}
    for item in data.get("unreached", []):
        out.setdefault(item["file"], []).append(item)
    return out


def report(elf_path: Path, executed: bytes, repo: Path, minimum: float | None = None,
           roots=("firmware/boards/", "firmware/app/")) -> tuple[list[str], bool]:
    """The report's lines, and whether the board and family sources reach ``minimum`` %."""
    files = coverage(elf_path, executed, roots)
    why = reasons(repo / "firmware" / "boards" / "hil-coverage.toml")
    lines = ["lines of the image executed on the virtual HIL (DWARF line table x the engine's marks)", ""]
    board_exec = board_total = 0
    for fc in files:
        pct = 100.0 * fc.executed / fc.total if fc.total else 100.0
        lines.append(f"{fc.path:52s} {fc.executed:4d} / {fc.total:4d}  {pct:5.1f} %")
        if fc.path.startswith("firmware/boards/"):
            board_exec += fc.executed
            board_total += fc.total
    lines.append("")
    ok = True
    if board_total:
        pct = 100.0 * board_exec / board_total
        lines.append(f"board and family sources: {board_exec} / {board_total} lines, {pct:.1f} %"
                     + (f" (at least {minimum:g} % required)" if minimum is not None else ""))
        ok = minimum is None or pct >= minimum
    lines.append("")
    lines.append("never executed:")
    for fc in files:
        src_path = repo / fc.path
        src = src_path.read_text().splitlines() if src_path.exists() else []
        for line, done in fc.lines.items():
            if done:
                continue
            text = src[line - 1].strip() if 0 < line <= len(src) else "?"
            before = "\n".join(src[max(0, line - 7):line - 1])
            because = next((r["why"] for r in why.get(fc.path, []) if "text" in r and r["text"] in text
                            and r.get("after", "") in before), None)
            if because is None:              # the file's own reason for the rest, if it has one
                because = next((r["why"] for r in why.get(fc.path, []) if "text" not in r), "no reason given")
            lines.append(f"  {fc.path}:{line}: {text}    -- {because}")
    return lines, ok


def main(argv: list[str] | None = None) -> int:
    import argparse
    ap = argparse.ArgumentParser(prog="python -m wmrtrack.hil.coverage", description=__doc__.split("\n\n")[0])
    ap.add_argument("elf")
    ap.add_argument("marks", help="the file name $WMRTRACK_HIL_COVERAGE gave (its image's digest is appended)")
    ap.add_argument("--min", type=float, help="fail (exit 1) below this share of the board and family lines, %%")
    ap.add_argument("--repo", default=str(Path(__file__).resolve().parents[3]))
    args = ap.parse_args(argv)
    marks = marks_file(Path(args.marks), Image.load(Path(args.elf)).digest)
    if not marks.exists():
        print(f"error: {marks} does not exist: run the HIL tests on {args.elf} with ${COVERAGE_ENV}={args.marks} "
              "(`make hil-coverage` does)", file=sys.stderr)
        return 2
    lines, ok = report(Path(args.elf), marks.read_bytes(), Path(args.repo), args.min)
    print("\n".join(lines))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
