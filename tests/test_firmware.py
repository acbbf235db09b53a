"""The STM32F407 firmware image: it builds with -Werror, contains no double precision,
fits its budgets, and its register map is checked against the reference manual."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import require_tool

ROOT = Path(__file__).resolve().parent.parent
FW = ROOT / "build" / "firmware"
ELF = FW / "wmrtrack.elf"
# The budgets (our figures; README): flash for code + constants, RAM for data + bss
# (the 16 KiB stack is reserved at the top of SRAM apart from them), and the worst-case stack.
FLASH_BUDGET = 48 * 1024
RAM_BUDGET = 16 * 1024
STACK_BUDGET = 4 * 1024


@pytest.fixture(scope="module")
def image(firmware_image):
    assert firmware_image == ELF
    return ELF


def sections(elf):
    out = subprocess.run(["arm-none-eabi-objdump", "-h", str(elf)], capture_output=True, text=True, check=True).stdout
    return {m.group(1): (int(m.group(2), 16), int(m.group(3), 16))
            for m in re.finditer(r"^\s*\d+\s+(\S+)\s+([0-9a-f]+)\s+([0-9a-f]+)", out, re.M)}


def test_image_files_are_written(image):
    for name in ("wmrtrack.elf", "wmrtrack.bin", "wmrtrack.hex", "wmrtrack.map"):
        assert (FW / name).stat().st_size > 0, name
    assert (FW / "wmrtrack.hex").read_text().startswith(":")


def test_vector_table_starts_the_image(image):
    sec = sections(image)
    assert sec[".isr_vector"][1] == 0x08000000
    words = (FW / "wmrtrack.bin").read_bytes()[:8]
    sp, reset = int.from_bytes(words[:4], "little"), int.from_bytes(words[4:], "little")
    assert sp == 0x20000000 + 128 * 1024 - 64               # top of SRAM, below the fault record (QEMU maps no CCM)
    nm = subprocess.run(["arm-none-eabi-nm", str(image)], capture_output=True, text=True, check=True).stdout
    addr = int(re.search(r"^([0-9a-f]+) T reset_handler$", nm, re.M).group(1), 16)
    assert reset == addr | 1                                  # a Thumb address


def test_no_double_precision_anywhere_in_the_image(image):
    dis = subprocess.run(["arm-none-eabi-objdump", "-d", str(image)], capture_output=True, text=True, check=True).stdout
    assert ".f64" not in dis
    nm = subprocess.run(["arm-none-eabi-nm", str(image)], capture_output=True, text=True, check=True).stdout
    helpers = re.findall(r"\b(__aeabi_[dfil]2d|__aeabi_d\w+|__\w+df[23]|__\w+df[si]f?)\b", nm)
    assert not helpers, helpers
    assert not re.search(r"\b(sinf|cosf|atan2f|powf|sqrtf|printf|malloc)\b", nm)


def test_flash_ram_and_stack_within_budget(image, capsys):
    sec = sections(image)
    flash = sec[".isr_vector"][0] + sec[".text"][0] + sec.get(".ARM.exidx", (0, 0))[0] + sec[".data"][0]
    ram = sec[".data"][0] + sec[".bss"][0] + 64        # + the fault record's 64 bytes
    p = subprocess.run([sys.executable, str(ROOT / "tools" / "stack_usage.py"), str(image), str(FW / "obj"), "--json"],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stdout
    stack = json.loads(p.stdout)
    assert flash <= FLASH_BUDGET and ram <= RAM_BUDGET and stack["worst_case_bytes"] <= STACK_BUDGET
    assert stack["worst_case_bytes"] <= sec[".stack"][0]
    assert ram + sec[".stack"][0] <= 128 * 1024                       # all of it in the 128 KB of SRAM
    with capsys.disabled():
        print(f"\n  firmware: flash {flash} B (budget {FLASH_BUDGET}), RAM {ram} B (budget {RAM_BUDGET}) "
              f"+ {sec['.stack'][0]} B stack in SRAM, worst-case stack {stack['worst_case_bytes']} B "
              f"(budget {STACK_BUDGET}): {' > '.join(stack['main_path'])}")


@pytest.mark.arm
def test_register_map_checks_can_fail(tmp_path):
    """A wrong base address in the register header stops the build, naming the manual."""
    require_tool("arm-none-eabi-gcc")
    regs = (ROOT / "firmware/boards/family/stm32f4/stm32f4_regs.h").read_text()
    bad = regs.replace("#define RCC_BASE         (AHB1_BASE + 0x3800u)", "#define RCC_BASE         (AHB1_BASE + 0x3400u)")
    assert bad != regs
    (tmp_path / "stm32f4_regs.h").write_text(bad)
    (tmp_path / "t.c").write_text('#include "stm32f4_regs.h"\nint x;\n')
    p = subprocess.run(["arm-none-eabi-gcc", "-std=c99", "-Wpedantic", "-Werror", "-c", str(tmp_path / "t.c"),
                        "-o", str(tmp_path / "t.o")], capture_output=True, text=True)
    assert p.returncode != 0 and "RM0090 table 1: RCC" in p.stderr


def test_both_boards_implement_the_whole_contract(image):
    contract = re.findall(r"^\w[\w\s\*]*?\b(board_\w+)\(", (ROOT / "firmware/boards/board.h").read_text(), re.M)
    assert len(contract) >= 14
    nm = subprocess.run(["arm-none-eabi-nm", str(image)], capture_output=True, text=True, check=True).stdout
    host = (ROOT / "firmware/boards/host/board_host.c").read_text()
    for fn in contract:
        assert re.search(rf" T {fn}$", nm, re.M), f"stm32f407 lacks {fn}"
        assert re.search(rf"^\w[\w\s\*]*\b{fn}\(", host, re.M), f"host lacks {fn}"


@pytest.mark.slow
@pytest.mark.arm
def test_a_compiler_flag_change_rebuilds_the_image_it_touched(tmp_path):
    """The objects depend on their flags (build/*.flags): building the image with
    -ffp-contract=fast must really recompile (its core now holds vfma), and building it
    again with the project's flags must give the contraction-free image back; otherwise
    `wmrtrack pil` could report bit-exact on an image built from other flags. (In a build
    folder of its own: the image in build/ is the one the other tests run on QEMU, in
    parallel with this one, and a contracted image there made them report mismatches.)"""
    require_tool("arm-none-eabi-objdump")
    sys.path.insert(0, str(ROOT / "bindings"))
    import build_wmr
    fma = re.compile(r"\bv(fma|fms|fnma|fnms)\.f32\b")
    obj = tmp_path / "firmware" / "obj" / "firmware" / "core" / "wmr.o"

    def build(*args):
        p = subprocess.run(["make", "-s", "-C", str(ROOT), f"BUILD={tmp_path}", "firmware", *args],
                           capture_output=True, text=True)
        assert p.returncode == 0, p.stdout + p.stderr
        text = subprocess.run(["arm-none-eabi-objdump", "-d", str(obj)], capture_output=True, text=True,
                              check=True).stdout
        return bool(fma.search(text))

    assert not build()
    contracted = " ".join(f for f in build_wmr.ARITHMETIC_FLAGS if f != "-ffp-contract=off") + " -ffp-contract=fast"
    try:
        assert build(f"CORE_ARITH_FLAGS={contracted}")
    finally:
        assert not build()


def test_provisioning_writes_the_sector_the_linker_keeps_for_the_key():
    """`make provision` erases and writes family.mk's key sector; the image reads the key
    from the linker script's KEYS region. One number in two files: they must agree."""
    family = (ROOT / "firmware/boards/family/stm32f4/family.mk").read_text()
    ld = (ROOT / "firmware/boards/family/stm32f4/stm32f407.ld").read_text()
    sector = int(re.search(r"^FAMILY_KEY_SECTOR\s*:=\s*(\S+)", family, re.M).group(1), 16)
    size = int(re.search(r"^FAMILY_KEY_SECTOR_SIZE\s*:=\s*(\S+)", family, re.M).group(1), 16)
    origin, length = re.search(r"KEYS \(r\)\s*:\s*ORIGIN = (0x[0-9A-Fa-f]+), LENGTH = (\d+)K", ld).groups()
    assert (sector, size) == (int(origin, 16), int(length) * 1024) == (0x080E0000, 128 * 1024)


def test_every_board_names_its_sources_and_the_makefile_builds_the_one_chosen():
    """A board folder is a board.mk and its sources; the Makefile refuses a board it does
    not have, and the host board, which is not an image."""
    for board in ("stm32f407", "host"):
        assert (ROOT / "firmware/boards" / board / "board.mk").is_file()
    for bad, why in (("host", "the host board is built into the Python extension"),
                     ("nope", "firmware/boards/nope/board.mk does not exist")):
        p = subprocess.run(["make", "-s", "-C", str(ROOT), "firmware", f"BOARD={bad}"], capture_output=True, text=True)
        assert p.returncode != 0 and why in p.stderr, p.stderr
