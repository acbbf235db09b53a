"""Coverage-guided fuzzing (libFuzzer, ASan, UBSan) of the C protocol decoder and of the
whole application on the host board, bounded: 30 s per target under CI, 10 s locally,
the two side by side; `make fuzz` runs each for 10 minutes. And the application fuzzer
shown able to fail: on an application whose stop leaves the PWM on, it finds that
within seconds."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import IN_CI, require_tool

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
@pytest.mark.fuzz
def test_the_decoder_and_the_application_fuzz_clean(capsys):
    require_tool("clang")
    seconds = 30 if IN_CI else 10
    p = subprocess.run(["make", "-s", "-C", str(ROOT), "fuzz", f"FUZZ_SECONDS={seconds}",
                        f"PY={sys.executable}", "STAMP="], capture_output=True, text=True, timeout=2 * seconds + 300)
    log = p.stdout + p.stderr
    assert p.returncode == 0, log[-3000:]
    assert "ERROR: AddressSanitizer" not in log and "runtime error" not in log and "deadly signal" not in log
    # one "DONE" line and one set of final stats per target, decoder first
    done = re.findall(r"#(\d+)\s+DONE\s+cov: (\d+)", log)
    rates = [int(r) for r in re.findall(r"stat::average_exec_per_sec:\s*(\d+)", log)]
    assert len(done) == 2 and len(rates) == 2, log[-2000:]
    (dec_runs, dec_cov), (app_runs, app_cov) = [(int(a), int(b)) for a, b in done]
    assert dec_runs > 1000 and dec_cov > 50 and app_runs > 500 and app_cov > 300
    with capsys.disabled():
        print(f"\n  fuzz, {seconds} s each: decoder {dec_runs} executions ({rates[0]}/s), {dec_cov} coverage points; "
              f"application {app_runs} executions ({rates[1]}/s), {app_cov} coverage points; no findings")


@pytest.mark.fuzz
def test_what_the_application_fuzzer_found_stays_fixed():
    """Every input in tests/fuzz-regressions once made the application fuzzer fail; each
    runs clean now. app-figure8-period-1e-30-*: a figure-eight period of about 1e-30 was
    accepted, and t / period overflowed the int32 the phase's integer part is taken in
    (undefined behaviour, UBSan in CI on 2026-12-20); the rule now asks for a period of
    a second at least."""
    require_tool("clang")
    p = subprocess.run(["make", "-s", "-C", str(ROOT), "build/fuzz/fuzz_app", f"PY={sys.executable}", "STAMP="],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    inputs = sorted((ROOT / "tests" / "fuzz-regressions").glob("app-*"))
    assert inputs
    run = subprocess.run([str(ROOT / "build" / "fuzz" / "fuzz_app"), *map(str, inputs)], capture_output=True,
                         text=True, timeout=120)
    assert run.returncode == 0 and "runtime error" not in run.stderr, run.stderr[-2000:]
    assert run.stderr.count("Executed ") == len(inputs)


@pytest.mark.slow
@pytest.mark.fuzz
def test_the_application_fuzzer_finds_a_stop_that_leaves_the_pwm_on(tmp_path):
    require_tool("clang")
    src = (ROOT / "firmware/app/wmr_app.c").read_text()
    zeroing = "        apply_pwm(app, 0u, 0, 0u, 0);      /* at once, whether or not another step follows */\n"
    assert zeroing in src
    (tmp_path / "wmr_app.c").write_text(src.replace(zeroing, ""))
    p = subprocess.run(["make", "-s", "-C", str(ROOT), f"FUZZ_DIR={tmp_path}", f"FUZZ_APP_C={tmp_path / 'wmr_app.c'}",
                        f"{tmp_path}/fuzz_app"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    corpus = tmp_path / "corpus"
    subprocess.run([sys.executable, str(ROOT / "tools" / "fuzz_corpus.py"), str(corpus), "app"], check=True,
                   capture_output=True)
    run = subprocess.run([str(tmp_path / "fuzz_app"), "-max_total_time=60", "-max_len=8192",
                          f"-artifact_prefix={tmp_path}/", str(corpus)], capture_output=True, text=True, timeout=300)
    assert run.returncode != 0 and "deadly signal" in run.stderr
    assert re.search(r"in check_invariants .*fuzz_app\.c", run.stderr), run.stderr[-2000:]
