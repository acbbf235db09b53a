"""The documentation stands alone and matches the tool: no reference to a file outside
the repository, every relative link resolves, every command is in the README's
reference."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _tracked() -> list[Path]:
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    return [ROOT / p for p in out.splitlines() if (ROOT / p).is_file()]


def test_no_file_refers_outside_the_repository():
    outside = re.compile(r"\.\./shared|SPEC\.md|STYLE\.md|/work/")
    this = Path(__file__).resolve()
    hits = [f"{p.relative_to(ROOT)}:{i}" for p in _tracked() if p.resolve() != this and p.suffix != ".npz"
            for i, line in enumerate(p.read_text(errors="replace").splitlines(), 1) if outside.search(line)]
    assert not hits, f"references to files outside the repository: {hits}"


def test_every_relative_link_of_the_docs_resolves():
    docs = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    broken = []
    for doc in docs:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", doc.read_text()):
            if "://" in target:
                continue
            if not (doc.parent / target).exists():
                broken.append(f"{doc.relative_to(ROOT)} -> {target}")
    assert not broken, broken
    readme = (ROOT / "README.md").read_text()
    for doc in docs[1:]:
        assert f"(docs/{doc.name})" in readme, f"README does not point to docs/{doc.name}"


def test_the_readme_reference_names_every_command():
    import argparse

    from wmrtrack.cli import build_parser
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    block = (ROOT / "README.md").read_text().split("## The command", 1)[1]
    missing = [c for c in sub.choices if not re.search(rf"wmrtrack [a-z|]*\b{re.escape(c)}\b", block)]
    assert not missing, f"commands missing from README's reference: {missing}"


def test_the_controllers_table_is_the_presets():
    """docs/measurements.md lists every controller preset, in order, with the description
    the CLI's help and the report read from presets.CONTROLLERS, and no other."""
    from wmrtrack.presets import CONTROLLERS
    text = (ROOT / "docs" / "measurements.md").read_text()
    table = text.split("| name | what it runs", 1)[1].split("\n\n", 1)[0].splitlines()[2:]
    rows = [(cells[1].strip().strip("`"), cells[2].strip()) for cells in (r.split("|") for r in table)]
    assert rows == [(name, p.description) for name, p in CONTROLLERS.items()]
