"""Coverage-guided fuzzing of the C protocol decoder (libFuzzer, ASan, UBSan), bounded:
60 s under CI, 15 s locally; `make fuzz` runs it for 10 minutes."""

import re
import subprocess
import sys
from pathlib import Path

from conftest import IN_CI, require_tool

ROOT = Path(__file__).resolve().parent.parent


def test_decoder_fuzzing_finds_nothing(capsys):
    require_tool("clang")
    seconds = 60 if IN_CI else 15
    p = subprocess.run(["make", "-s", "-C", str(ROOT), "fuzz", f"FUZZ_SECONDS={seconds}",
                        f"PY={sys.executable}", "STAMP="], capture_output=True, text=True, timeout=seconds + 240)
    log = p.stdout + p.stderr
    assert p.returncode == 0, log[-3000:]
    assert "ERROR: AddressSanitizer" not in log and "runtime error" not in log and "deadly signal" not in log
    runs = int(re.search(r"stat::number_of_executed_units:\s*(\d+)", log).group(1))
    cov = max(int(c) for c in re.findall(r"cov: (\d+)", log))
    assert runs > 1000 and cov > 50
    with capsys.disabled():
        print(f"\n  fuzz: {runs} executions in {seconds} s, {cov} coverage points (libFuzzer cov), no findings")
