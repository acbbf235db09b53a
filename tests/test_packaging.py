"""The package as a user gets it: an sdist built from this tree, a wheel built from that
sdist, installed into a fresh virtual environment, run outside the checkout.

The wheel is built from the unpacked sdist (not from the checkout), so a file the sdist
leaves out fails the build here, as it would on a user's machine. About a minute and a
half: `python -m build` fetches its build requirements and the fresh environment its
dependencies from the package index (or pip's cache).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest

import wmrtrack
from conftest import WMRTRACK

ROOT = Path(__file__).resolve().parents[1]
FIRMWARE_ELF = ROOT / "build" / "firmware" / "wmrtrack.elf"

#: every test here builds the sdist or the venv it installs into (about a minute)
pytestmark = pytest.mark.slow

#: what the extensions are built from, and the firmware's sources
MUST_SHIP = ("LICENSE", "README.md", "Makefile", "setup.py", "pyproject.toml", "bindings/build_wmr.py",
             "bindings/build_host.py", "bindings/wmr_cdef.h", "firmware/core/wmr.h", "firmware/core/wmr.c",
             "firmware/core/core.mk", "firmware/core/wmr_constants.h", "firmware/proto/wmr_msgs.h",
             "firmware/proto/messages.toml", "firmware/app/wmr_app.c", "firmware/app/wmr_version.h",
             "firmware/boards/host/board_host.c", "firmware/boards/host/board.mk",
             "firmware/boards/stm32f407/board.mk", "firmware/boards/stm32f407/board_pins.h",
             "firmware/boards/family/stm32f4/family.mk",
             "firmware/boards/family/stm32f4/stm32f407.ld", "firmware/proto/wmr_wire.c",
             "host/csrc/wmr_plant.c", "host/csrc/hil_cpu.c", "host/csrc/hil_scs.c", "host/csrc/hil_usart.c",
             "firmware/boards/hil-coverage.toml", "host/wmrtrack/scenarios/paper.toml")
BUILD_OUTPUTS = (".o", ".so", ".elf", ".bin", ".hex", ".map", ".su", ".pyc")


def _run(cmd, cwd=None, timeout=600, env=None):
    p = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)
    assert p.returncode == 0, f"{' '.join(map(str, cmd))} failed:\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}"
    return p


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(sdist members, wheel path, the fresh environment's `wmrtrack`)."""
    tmp = tmp_path_factory.mktemp("packaging")
    _run([sys.executable, "-m", "build", "--sdist", "-o", tmp / "dist", ROOT], timeout=900)
    (sdist,) = (tmp / "dist").glob("wmrtrack-*.tar.gz")
    with tarfile.open(sdist) as tar:
        members = [m.name.split("/", 1)[1] for m in tar.getmembers() if "/" in m.name]
        tar.extractall(tmp / "src", filter="data")
    (unpacked,) = (tmp / "src").iterdir()
    _run([sys.executable, "-m", "build", "--wheel", "-o", tmp / "built", unpacked], timeout=900)
    (built,) = (tmp / "built").glob("wmrtrack-*.whl")
    # the platform tag PyPI takes: auditwheel checks the extensions' libraries and symbol
    # versions and retags (a linux_x86_64 wheel is refused by PyPI)
    # (patchelf, from PyPI, is installed beside this Python, which may not be on PATH)
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}")
    _run([sys.executable, "-m", "auditwheel", "repair", "-w", tmp / "dist", built], timeout=300, env=env)
    (wheel,) = (tmp / "dist").glob("wmrtrack-*.whl")
    _run([sys.executable, "-m", "venv", tmp / "venv"])
    _run([tmp / "venv" / "bin" / "python", "-m", "pip", "install", "--quiet", wheel], timeout=900)
    return members, wheel, tmp / "venv" / "bin" / "wmrtrack", tmp


def test_the_sdist_holds_the_sources_of_the_extensions_and_the_firmware(installed):
    members, *_ = installed
    missing = [f for f in MUST_SHIP if f not in members]
    assert not missing, f"the sdist leaves out {missing}"
    outputs = [m for m in members if m.endswith(BUILD_OUTPUTS)]
    assert not outputs, f"the sdist holds build outputs: {outputs}"
    assert not any(m.startswith((".venv/", "build/", "out/")) for m in members)


def test_the_wheel_is_tagged_abi3_like_its_extensions_and_manylinux_as_pypi_requires(installed):
    import platform
    import re
    import zipfile
    _, wheel, _, _ = installed
    name, version, python_tag, abi_tag, platform_tag = wheel.stem.split("-")
    assert (name, version) == ("wmrtrack", wmrtrack.__version__)
    assert (python_tag, abi_tag) == ("cp311", "abi3")
    # PEP 600: manylinux_<glibc major>_<minor>_<arch>, the glibc the extensions' symbols need
    assert re.fullmatch(rf"manylinux_2_\d+_{platform.machine()}", platform_tag), platform_tag
    p = _run([sys.executable, "-m", "auditwheel", "show", wheel])
    assert f'"{platform_tag}"' in p.stdout, p.stdout
    names = zipfile.ZipFile(wheel).namelist()
    extensions = sorted(n for n in names if n.endswith(".so"))
    assert extensions == ["wmrtrack/_hil.abi3.so", "wmrtrack/_plant.abi3.so", "wmrtrack/_wmr.abi3.so"]
    assert f"wmrtrack-{version}.dist-info/licenses/LICENSE" in names
    meta = zipfile.ZipFile(wheel).read(f"wmrtrack-{version}.dist-info/METADATA").decode()
    assert "License-Expression: MIT" in meta and "Project-URL: Paper, https://doi.org/" in meta
    # one top-level package: the C sources are the sdist's, not an importable `csrc`
    assert zipfile.ZipFile(wheel).read(f"wmrtrack-{version}.dist-info/top_level.txt").decode().split() == ["wmrtrack"]
    assert not [n for n in names if not n.startswith(("wmrtrack/", f"wmrtrack-{version}.dist-info/"))]


def test_the_metadata_says_what_pypi_shows_and_the_python_it_needs(installed):
    import tomllib
    import zipfile
    _, wheel, exe, tmp = installed
    meta = zipfile.ZipFile(wheel).read(f"wmrtrack-{wmrtrack.__version__}.dist-info/METADATA").decode()
    fields = [line.split(": ", 1) for line in meta.split("\n\n", 1)[0].splitlines() if ": " in line]
    classifiers = {v for k, v in fields if k == "Classifier"}
    for c in ("Topic :: Scientific/Engineering :: Robotics", "Topic :: Software Development :: Embedded Systems",
              "Programming Language :: Python :: 3.11", "Topic :: Scientific/Engineering"):
        assert c in classifiers, c
    assert dict(fields)["Author"] and "robotics" in dict(fields)["Keywords"]
    # Requires-Python is the project's (3.11: the package's modules use its tomllib), and
    # the Python the installed package runs under here satisfies it
    from packaging.specifiers import SpecifierSet
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert dict(fields)["Requires-Python"] == project["requires-python"] == ">=3.11"
    p = _run([tmp / "venv" / "bin" / "python", "-c", "import platform; print(platform.python_version())"])
    assert p.stdout.strip() in SpecifierSet(project["requires-python"])
    p = subprocess.run([tmp / "venv" / "bin" / "python", "-c", "import csrc"], capture_output=True, text=True)
    assert p.returncode != 0 and "No module named 'csrc'" in p.stderr


def test_the_installed_package_runs_a_scenario_as_the_checkout_does(installed):
    _, _, exe, tmp = installed
    outside = tmp / "elsewhere"
    outside.mkdir()
    p = _run([exe, "--version"], cwd=outside)
    assert p.stdout.startswith(f"wmrtrack {wmrtrack.__version__} (firmware {wmrtrack.__version__},")
    args = ["sim", "--scenario", "paper", "--duration", "3", "--model", "c", "--json"]
    mine = json.loads(_run([exe, *args], cwd=outside).stdout)["metrics"]
    checkout = json.loads(_run([WMRTRACK, *args]).stdout)["metrics"]
    # the same C core from the same sources and flags: the same numbers, exactly
    assert mine == checkout
    assert mine["final_mode"] == "RUN" and mine["steps"] == 300


@pytest.mark.arm
@pytest.mark.qemu
def test_pil_from_the_installed_package_says_how_to_get_an_image_or_runs_the_given_one(installed):
    _, _, exe, tmp = installed
    env = {k: v for k, v in os.environ.items() if k != "WMRTRACK_FIRMWARE"}
    p = subprocess.run([exe, "pil", "--scenario", "paper", "--duration", "1"], cwd=tmp, capture_output=True,
                       text=True, timeout=120, env=env)
    assert p.returncode == 2
    assert "installed without its source tree" in p.stderr and "--image" in p.stderr and "make firmware" in p.stderr
    from conftest import require_tool
    require_tool("qemu-system-arm")
    _run(["make", "-s", "-C", ROOT, "firmware"], timeout=600)
    p = _run([exe, "pil", "--scenario", "paper", "--duration", "1", "--image", FIRMWARE_ELF], cwd=tmp, env=env)
    assert p.stdout.startswith("bit-exact: 100 steps"), p.stdout
