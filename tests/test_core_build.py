"""The C core as built: strict flags on host and ARM, no double precision and no libm
in the object code, a fresh extension, and a lockstep check that can fail."""

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import require_tool
from wmrtrack import sil
from wmrtrack.harness.lockstep import lockstep_scenario

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bindings"))
import build_wmr  # noqa: E402

OWN = r"(wmr_\w+|atan_unit|sin_poly|cos_poly|log2_pos|exp2_range|two_pow_int|reduce_two_pi|" \
      r"first_broken_\w+|derive|whole_steps|reset_reference|ref_velocities|" \
      r"ref_advance|fal|channel_\w+|eso_gain|state_finite|output_finite|saturate|wrap16|age_next|" \
      r"gyro_lsb|compare_exact)(\.\w+)*"
ALLOWED_CALLS = re.compile(rf"^({OWN}|memcpy|memset)$")
# double-precision VFP instructions carry .f64 (vadd.f64, vcvt.f64.f32, ...); d-register
# pushes that save s16-s31 across calls are not arithmetic and are allowed
ARM_DOUBLE = re.compile(r"\.f64\b")
X86_DOUBLE = re.compile(r"\b(v?(add|sub|mul|div|sqrt|min|max)sd|v?cvt(ss2sd|sd2ss|si2sd|sd2si|tsd2si)|v?u?comisd|"
                        r"v?movsd)\b")


# calls in relocatable objects, read from their relocations (objdump -r)
ARM_CALL = r"R_ARM_THM_(?:CALL|JUMP24)\s+(\w+)"
X86_CALL = r"R_X86_64_PLT32\s+(\w+)"


def make(target):
    p = subprocess.run(["make", "-s", "-C", str(ROOT), target], capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr
    return p


def disassembly(objdump, objects):
    p = subprocess.run([objdump, "-d", "-r", "--no-show-raw-insn", *map(str, objects)], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    return p.stdout


def calls(text, pattern):
    return {m.group(1) for m in re.finditer(pattern, text)}


def double_or_foreign(text, double_re, call_re):
    bad = [line.strip() for line in text.splitlines() if double_re.search(line.split("\t")[-1] if "\t" in line else "")]
    foreign = sorted(c for c in calls(text, call_re) if not ALLOWED_CALLS.match(c))
    return bad, foreign


@pytest.mark.arm
def test_core_builds_warning_free_with_strict_flags_on_host_and_arm():
    require_tool("arm-none-eabi-gcc")
    make("core-check")
    for target in ("host", "arm"):
        for obj in ("wmr.o", "wmr_math.o"):
            assert (ROOT / "build" / "core" / target / obj).stat().st_size > 1000


@pytest.mark.arm
def test_arm_object_code_has_no_double_precision_and_no_libm():
    require_tool("arm-none-eabi-objdump")
    make("core-arm")
    text = disassembly("arm-none-eabi-objdump", sorted((ROOT / "build/core/arm").glob("*.o")))
    bad, foreign = double_or_foreign(text, ARM_DOUBLE, ARM_CALL)
    assert not bad, bad[:5]
    assert not foreign, foreign
    assert "wmr_sincosf" in calls(text, ARM_CALL)   # the call check sees calls at all
    assert "vsqrt.f32" in text          # sqrtf is the single instruction
    assert re.search(r"vmul\.f32", text)


def test_host_object_code_has_no_double_precision_and_no_libm():
    make("core-host")
    text = disassembly("objdump", sorted((ROOT / "build/core/host").glob("*.o")))
    bad, foreign = double_or_foreign(text, X86_DOUBLE, X86_CALL)
    assert not bad, bad[:5]
    assert not foreign, foreign
    assert "wmr_sincosf" in calls(text, X86_CALL)
    assert "sqrtss" in text


BAD_C = "float sinf(float);\nfloat f(float x) { double d = x; return (float)(d * 0.1 / 3.0) + sinf(x); }\n"


@pytest.mark.arm
def test_the_disassembly_checks_catch_double_and_libm(tmp_path):
    """The checks above can fail: a function using double and sinf is flagged. On the
    M4F (single-precision FPU) double becomes soft-float helper calls (__aeabi_d*)."""
    require_tool("arm-none-eabi-gcc")
    src = tmp_path / "bad.c"
    src.write_text(BAD_C)
    flags = build_wmr.ARITHMETIC_FLAGS + build_wmr._make_variable("CORE_ARM_FLAGS")
    subprocess.run(["arm-none-eabi-gcc", *flags, "-c", str(src), "-o", str(tmp_path / "arm.o")], check=True)
    _, foreign = double_or_foreign(disassembly("arm-none-eabi-objdump", [tmp_path / "arm.o"]), ARM_DOUBLE,
                                   ARM_CALL)
    assert "sinf" in foreign and any(c.startswith("__aeabi_d") or c.startswith("__aeabi_f2d") for c in foreign)
    subprocess.run(["gcc", *build_wmr.ARITHMETIC_FLAGS, "-c", str(src), "-o", str(tmp_path / "host.o")], check=True)
    bad, foreign = double_or_foreign(disassembly("objdump", [tmp_path / "host.o"]), X86_DOUBLE,
                                     X86_CALL)
    assert bad and "sinf" in foreign


def test_generated_files_are_fresh():
    p = subprocess.run([sys.executable, str(ROOT / "tools" / "gen"), "--check"], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr


def test_missing_extension_says_how_to_build_it():
    with pytest.raises(sil.CoreBuildError, match="make setup"):
        sil.load("wmrtrack._wmr_not_built")


def build_variant(tmp_path, name, extra_flags=(), patch=None):
    """A variant of the core, built like the real one into tmp_path."""
    src = tmp_path / "core"
    shutil.copytree(ROOT / "firmware" / "core", src)
    if patch is not None:
        path, old, new = patch
        text = (src / path).read_text()
        assert text.count(old) == 1, f"patch target not unique in {path}: {old}"
        (src / path).write_text(text.replace(old, new))
    ffi = build_wmr.make_builder(name, src, tuple(extra_flags))
    return sil.load_file(Path(ffi.compile(tmpdir=str(tmp_path / "build"))))


@pytest.mark.slow
def test_stale_extension_is_refused(tmp_path):
    variant = build_variant(tmp_path, "_wmr_stale", patch=("wmr.c", "#include <float.h>", "#include <float.h>\n/* edited */"))
    mod = type("M", (), {"ffi": variant.ffi, "lib": variant.lib, "__file__": "variant"})
    with pytest.raises(sil.CoreBuildError, match="stale"):
        sil.check_fresh(mod)
    sil.check_fresh(type("M", (), {"ffi": sil.load().ffi, "lib": sil.load().lib, "__file__": "built"}))


def cpu_has_fma():
    try:
        return " fma " in (" " + Path("/proc/cpuinfo").read_text().replace("\n", " ") + " ")
    except OSError:
        return False


@pytest.mark.parametrize("name, flags, patch", [
    ("_wmr_fma", ("-mfma", "-ffp-contract=fast"), None),
    ("_wmr_reordered", (), ("wmr.c", "ctx->cfg.ky * vr * o.ey /", "ctx->cfg.ky * (vr * o.ey) /")),
])
@pytest.mark.slow
def test_lockstep_reports_a_realistic_mistake(tmp_path, paper, name, flags, patch):
    """Fused multiply-adds (what -ffp-contract=fast does on an FMA machine) or one
    product regrouped: lockstep must name the first step and field that differ."""
    if flags and not cpu_has_fma():
        # -mfma code would not run here; the regrouped-product variant still shows the check failing
        pytest.skip("this CPU has no FMA instructions")
    variant = build_variant(tmp_path, name, flags, patch)
    result = lockstep_scenario(paper, steps=600, core=variant)
    assert not result.ok
    print(f"{name}: {result}")
    m = result.mismatch
    assert 0 <= m.step < 600 and m.field
    assert f"step {m.step}, field {m.field}" in str(result) and "0x" in str(result)
    # and the real build passes the same check
    assert lockstep_scenario(paper, steps=600).ok


# One-operation changes of the C core that a port could make unnoticed. Each must fail
# `wmrtrack lockstep`, and the verdict names the check that caught it.
ONE_OPERATION_CHANGES = {
    "ESO sum reordered": ("wmr_law_ismc.c", "Ts * (st->dhat - g->alpha1 * l->e1 + g->b0 * u_applied)",
                          "Ts * (st->dhat + g->b0 * u_applied - g->alpha1 * l->e1)"),
    "2/pi of g(t) one ulp up": ("wmr_laws.c", "WMR_TWO_OVER_PI_F * wmr_atanf(eps * time->t)",
                                "0x1.45f308p-1f * wmr_atanf(eps * time->t)"),
    "fused multiply-add in the TD": ("wmr_law_ismc.c",
                                     "n.z2 = st->z2 + Ts * (-ch->d.td_a * (st->z1 - yK) - ch->d.td_b * st->z2);",
                                     "n.z2 = __builtin_fmaf(Ts, -ch->d.td_a * (st->z1 - yK) - ch->d.td_b * st->z2, st->z2);"),
}


@pytest.mark.slow
@pytest.mark.parametrize("change", list(ONE_OPERATION_CHANGES))
def test_lockstep_catches_one_operation_changes_and_names_the_check(tmp_path, paper, change, capsys):
    from wmrtrack.harness.lockstep import check_scenario
    from wmrtrack.scenario import with_duration
    variant = build_variant(tmp_path, "_wmr_" + re.sub(r"\W+", "_", change), patch=ONE_OPERATION_CHANGES[change])
    verdict = check_scenario(with_duration(paper, 3.0), core=variant)
    assert not verdict.ok
    assert verdict.failed_check == "MIL-f32 vs SIL bit for bit"
    m = verdict.lockstep.mismatch
    assert verdict.lines()[-1] == "lockstep: FAIL (MIL-f32 vs SIL bit for bit)"
    with capsys.disabled():
        print(f"\n  {change}: caught by {verdict.failed_check}, step {m.step}, field {m.field}")


ARM_FMA = re.compile(r"\bv(fma|fms|fnma|fnms)\.f32\b")


def arm_core_objects(out_dir, extra_flags=()):
    """The core's ARM objects compiled with the firmware's flags (plus ``extra_flags``)."""
    require_tool("arm-none-eabi-gcc")
    out_dir.mkdir(parents=True, exist_ok=True)
    flags = build_wmr.ARITHMETIC_FLAGS + build_wmr._make_variable("CORE_ARM_FLAGS") + list(extra_flags)
    objects = []
    for src in build_wmr.CORE_SOURCES:
        obj = out_dir / (Path(src).stem + ".o")
        subprocess.run(["arm-none-eabi-gcc", *flags, "-ffreestanding", f"-I{build_wmr.CORE}", "-c",
                        str(build_wmr.CORE / src), "-o", str(obj)], check=True)
        objects.append(obj)
    return objects


@pytest.mark.arm
def test_arm_objects_of_the_core_have_no_fused_multiply_add():
    """The M4F has vfma: an FMA contraction on the target changes roundings that no host
    run shows. The objects the firmware links (make core-arm) hold none."""
    require_tool("arm-none-eabi-objdump")
    make("core-arm")
    text = disassembly("arm-none-eabi-objdump", sorted((ROOT / "build/core/arm").glob("*.o")))
    assert re.search(r"vmul\.f32", text) and re.search(r"vadd\.f32", text)
    fused = [line.strip() for line in text.splitlines() if ARM_FMA.search(line)]
    assert not fused, fused[:5]


@pytest.mark.arm
def test_the_fma_check_catches_ffp_contract_fast_on_arm(tmp_path, capsys):
    """The check above can fail: the same sources with -ffp-contract=fast (after the
    project's -ffp-contract=off, so it wins) give vfma/vfms in the ARM objects."""
    require_tool("arm-none-eabi-objdump")
    text = disassembly("arm-none-eabi-objdump", arm_core_objects(tmp_path, ["-ffp-contract=fast"]))
    fused = [line for line in text.splitlines() if ARM_FMA.search(line)]
    assert fused
    with capsys.disabled():
        print(f"\n  -ffp-contract=fast on ARM: caught by the object check, {len(fused)} fused instructions")
