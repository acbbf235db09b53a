"""Every command refuses bad input with one line naming the input and the rule, exit
status 2, no traceback and no output file (issue: truthful checks, part 4)."""

import subprocess
from pathlib import Path

import pytest

from conftest import WMRTRACK
from wmrtrack.analysis.runio import COLUMNS



def raw_bytes(name, data):
    def prepare(d):
        (d / name).write_bytes(data)
        return str(d / name)
    return prepare


def scenario(text):
    return raw_bytes("s.toml", text.encode())


def extends_field(table):
    return scenario('[scenario]\nextends = "field"\n' + table)


HEADER = ",".join(COLUMNS) + "\n"
ROW = ",".join("RUN" if c == "mode" else "" if c == "fault" else "0" for c in COLUMNS) + "\n"

# (id, argv after `wmrtrack` with {f} for the prepared file, preparation, words the error names)
CASES = [
    ("sim duration < Ts", ["sim", "--scenario", "paper", "--duration", "0.001"], None, "control period"),
    ("sweep duration < Ts", ["sweep", "--scenario", "paper", "--runs", "2", "--duration", "0.001"], None,
     "control period"),
    ("lockstep duration < Ts", ["lockstep", "--scenario", "paper", "--duration", "0.001"], None, "control period"),
    ("report duration < Ts", ["report", "--out", "{d}/rep", "--duration", "0.001"], None, "control period"),
    ("sim duration 1e9", ["sim", "--scenario", "paper", "--duration", "1e9"], None, "fit its 2 GiB"),
    ("sweep chunk too big", ["sweep", "--scenario", "paper", "--runs", "100", "--duration", "20000"], None,
     "smaller --chunk"),
    ("report duration too long", ["report", "--out", "{d}/rep", "--duration", "20000"], None, "robot-steps"),
    ("scenario not UTF-8", ["sim", "--scenario", "{f}"], raw_bytes("s.toml", b"\xff\xfe[scenario]\n"), "UTF-8"),
    ("metrics header only", ["metrics", "{f}"], raw_bytes("r.csv", HEADER.encode()), "no steps"),
    ("metrics empty NPZ", ["metrics", "{f}"], raw_bytes("r.npz", b""), "not an NPZ run file"),
    ("metrics garbage NPZ", ["metrics", "{f}"], raw_bytes("r.npz", bytes(range(256)) * 3), "not an NPZ run file"),
    ("plot random bytes", ["plot", "{f}", "--out", "{d}/plots"], raw_bytes("r.csv", bytes(range(128, 256)) * 4),
     "not UTF-8"),
    ("metrics NaN in k", ["metrics", "{f}"], raw_bytes("r.csv", (HEADER + ROW.replace("0", "nan", 1)).encode()),
     "column k"),
    ("metrics unknown fault", ["metrics", "{f}"],
     raw_bytes("r.csv", (HEADER + ROW[:ROW.index("RUN,") + 4] + "gremlins" + ROW[ROW.index("RUN,") + 4:]).encode()),
     "column fault"),
    ("r_caster = 0", ["sim", "--scenario", "{f}"], extends_field('[[disturbance]]\nkind = "omni-rollers"\nr_caster = 0\n'),
     "r_caster > 0"),
    ("width = 0", ["sim", "--scenario", "{f}"], extends_field('[[disturbance]]\nkind = "uneven-ground"\nwidth = 0\n'),
     "width > 0"),
    ("bumps < 0", ["sim", "--scenario", "{f}"], extends_field('[[disturbance]]\nkind = "uneven-ground"\nbumps = -1\n'),
     "bumps >= 0"),
    ("Ra = 0", ["sim", "--scenario", "{f}"], extends_field('[actuator]\nkind = "dc-motor"\nRa = 0\n'), "Ra > 0"),
    ("NaN scale", ["sim", "--scenario", "{f}"],
     scenario('[scenario]\nextends = "paper"\n[[disturbance]]\nkind = "paper"\nscale = nan\n'), "scale finite"),
    ("NaN initial theta", ["sim", "--scenario", "{f}"],
     scenario('[scenario]\nextends = "paper"\n[plant.initial]\ntheta = nan\n'), "theta finite"),
    ("board port out of range", ["board", "--listen", "tcp://127.0.0.1:99999"], None, "PORT <= 65535"),
    ("sim --foxglove port out of range", ["sim", "--scenario", "paper", "--foxglove", "99999"], None,
     "expected [HOST:]PORT with 1 <= PORT <= 65535"),
    ("board --qemu --ros2", ["board", "--qemu", "--ros2"], None, "stream from the client"),
    ("sim --controller twice", ["sim", "--scenario", "paper", "--controller", "dcl,dcl"], None,
     "names a controller twice"),
    ("sweep --controllers ,", ["sweep", "--scenario", "paper", "--runs", "2", "--controllers", ","], None,
     "names no controller"),
    ("sweep unknown controller", ["sweep", "--scenario", "paper", "--runs", "2", "--controllers", "dcl,pid"], None,
     "unknown controller 'pid'"),
    ("sweep --workers 0", ["sweep", "--scenario", "paper", "--runs", "2", "--workers", "0"], None, "workers"),
    ("sweep --out x.txt", ["sweep", "--scenario", "paper", "--runs", "2", "--out", "{d}/x.txt"], None, "FILE.csv"),
    ("sim --out x.txt", ["sim", "--scenario", "paper", "--out", "{d}/x.txt"], None, "output must end in .csv, .npz or .mcap"),
]


@pytest.mark.parametrize("argv, prepare, words", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_exit_2_and_no_output(tmp_path, argv, prepare, words):
    f = prepare(tmp_path) if prepare else ""
    before = set(tmp_path.rglob("*"))
    args = [a.format(f=f, d=tmp_path) for a in argv]
    p = subprocess.run([str(WMRTRACK), *args], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert p.returncode == 2, p.stdout + p.stderr
    lines = [line for line in p.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("wmrtrack: error: "), p.stderr
    assert "Traceback" not in p.stderr and words in lines[0], lines[0]
    assert set(tmp_path.rglob("*")) == before, "a refused command left files behind"


def test_a_broken_pipe_is_quiet():
    p = subprocess.run(f"'{WMRTRACK}' sim --scenario paper --duration 2 --json | head -c 10", shell=True,
                       capture_output=True, text=True, timeout=120)
    assert p.stdout == '{\n  "scena' and p.stderr == "", p.stderr


def test_a_failed_write_leaves_no_file_that_looks_valid(tmp_path, monkeypatch):
    """write_run goes through a temporary file: a write that fails half-way leaves
    neither the target nor the temporary file."""
    import numpy as np

    from wmrtrack.analysis import runio
    cols = {c: np.zeros(3) for c in COLUMNS}
    cols["mode"] = np.array(["RUN"] * 3)
    cols["fault"] = np.array([""] * 3)

    def half(path, cols):
        Path(path).write_text("k,t\n0,")
        raise OSError("disk full")

    monkeypatch.setattr(runio, "write_csv", half)
    with pytest.raises(OSError, match="disk full"):
        runio.write_run(tmp_path / "run.csv", cols, "paper", "f32")
    assert list(tmp_path.iterdir()) == []


def test_the_metrics_table_labels_the_late_window_it_used(tmp_path):
    out = tmp_path / "r.csv"
    assert subprocess.run([str(WMRTRACK), "sim", "--scenario", "paper", "--duration", "3", "--out", str(out),
                           "--quiet"], capture_output=True).returncode == 0
    p = subprocess.run([str(WMRTRACK), "metrics", str(out), "--transient", "1.5"], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert "xe std t>1.5s" in p.stdout and "t>20s" not in p.stdout


def _capture_bytes(meta: bytes) -> bytes:
    import struct
    return b"WMRCAP01" + struct.pack("<I", len(meta)) + meta


@pytest.mark.parametrize("data, words", [
    (b"not a capture at all", "not a wmrtrack capture"),
    (_capture_bytes(b"{not json"), "metadata is not JSON"),
    (_capture_bytes(b"[1, 2]"), "not an object"),
    (_capture_bytes(b'{"port": "x"}')[:-5], "truncated header"),
    (_capture_bytes(b'{"port": "x"}'), "no STEP_RESULT"),
], ids=["magic", "json", "array", "truncated header", "empty"])
def test_export_of_a_bad_capture_is_one_line(tmp_path, data, words):
    cap = tmp_path / "c.cap"
    cap.write_bytes(data)
    p = subprocess.run([str(WMRTRACK), "export", str(cap), "--out", str(tmp_path / "o.csv")], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in p.stderr, p.stderr
    assert not (tmp_path / "o.csv").exists()


def test_export_of_a_truncated_capture_says_so(tmp_path):
    from wmrtrack.boards.cframes import board_stream
    from wmrtrack.boards.capture import CaptureWriter
    from wmrtrack.proto import codec
    from wmrtrack.scenario import load_scenario
    cap = tmp_path / "c.cap"
    with CaptureWriter(cap, {"port": "test"}) as w:
        for f in codec.Splitter().feed(board_stream(load_scenario("paper"), steps=20))[0]:
            w.write(0, f)
    cap.write_bytes(cap.read_bytes()[:-7])
    p = subprocess.run([str(WMRTRACK), "export", str(cap), "--out", str(tmp_path / "o.csv")], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert "truncated" in p.stderr and (tmp_path / "o.csv").exists()
