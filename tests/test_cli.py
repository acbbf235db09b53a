"""The installed `wmrtrack` command and the run files it writes."""

import json
import subprocess

import numpy as np
import pytest

from conftest import WMRTRACK
from wmrtrack.analysis.compare import first_mismatch
from wmrtrack.analysis.runio import COLUMNS, RunFileError, read_run, with_mode_names, write_run
from wmrtrack.golden.controller import FLOAT_FIELDS
from wmrtrack.harness.closed_loop import run

HEADER = ("k,t,x,y,theta,v,omega,xr,yr,thetar,xe,ye,thetae,ex,ey,vK,omegaK,tauL,tauR,dutyL,dutyR,mode,fault,"
          "v_z1,v_z2,v_yhat,v_dhat,v_I,v_s,v_e,v_e1,v_u,w_z1,w_z2,w_yhat,w_dhat,w_I,w_s,w_e,w_e1,w_u,"
          # appended by the sensor front-end issue: what the loops saw, sensor state, PWM
          "meas_x,meas_y,meas_theta,meas_v,meas_omega,gyro_rate,uwb_x,uwb_y,sensor_flags,pwmL,pwmR,dirL,dirR")


def wmr(*args, check=True):
    assert WMRTRACK.exists(), f"{WMRTRACK} missing: run `make setup` (pip install -e .)"
    p = subprocess.run([str(WMRTRACK), *args], capture_output=True, text=True, timeout=600)
    if check:
        assert p.returncode == 0, p.stderr
    return p


def test_sim_json_and_csv(tmp_path):
    out = tmp_path / "run.csv"
    p = wmr("sim", "--scenario", "paper", "--duration", "3", "--model", "f32", "--out", str(out), "--json")
    data = json.loads(p.stdout)
    assert data["scenario"] == "paper" and data["model"] == "f32" and data["controller"] == "dcl"
    assert data["metrics"]["final_mode"] == "RUN" and data["metrics"]["steps"] == 300
    assert data["metrics"]["xe_std_late"] is None   # no t > 20 s in a 3 s run
    assert out.read_text().splitlines()[0] == HEADER


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_run_files_read_back_bit_for_bit(tmp_path, paper, suffix):
    rec = run(paper, "f32", steps=120)
    cols = with_mode_names(rec.robot(0))
    path = tmp_path / f"r{suffix}"
    write_run(path, cols, "paper", "f32")
    back = read_run(path)
    assert tuple(back) == COLUMNS
    as32 = {f: back[f].astype(np.float32) for f in FLOAT_FIELDS}
    for f in ("sensor_flags", "pwmL", "pwmR", "dirL", "dirR"):
        assert np.array_equal(back[f], cols[f].astype(np.int64)), f
    assert first_mismatch({f: cols[f] for f in FLOAT_FIELDS}, as32, FLOAT_FIELDS) is None
    assert np.array_equal(back["x"], cols["x"]) and np.array_equal(back["k"], cols["k"])
    assert back["mode"].tolist() == ["RUN"] * 120 and back["fault"].tolist() == [""] * 120


def test_table1_reports_the_fault(tmp_path):
    out = tmp_path / "t1.csv"
    p = wmr("sim", "--scenario", "paper-table1", "--duration", "1", "--out", str(out), "--json")
    m = json.loads(p.stdout)["metrics"]
    assert m["final_mode"] == "FAULT" and m["fault"] == "divergence" and m["fault_time"] < 1.0
    rows = out.read_text().splitlines()
    assert rows[-1].split(",")[21:23] == ["FAULT", "divergence"]


def test_text_table_and_metrics_side_by_side(tmp_path):
    a, b = tmp_path / "a-f64.csv", tmp_path / "b-f32.csv"
    p = wmr("sim", "--scenario", "paper", "--duration", "2", "--model", "f64", "--out", str(a))
    assert "xe std [m]" in p.stdout and "paper/f64" in p.stdout
    wmr("sim", "--scenario", "paper", "--duration", "2", "--model", "f32", "--out", str(b), "--quiet")
    p = wmr("metrics", str(a), str(b))
    first = p.stdout.splitlines()[0]
    assert "a-f64" in first and "b-f32" in first
    assert any(line.startswith("final mode") and line.count("RUN") == 2 for line in p.stdout.splitlines())


def test_scenarios_lists_one_line_each():
    p = wmr("scenarios")
    names = [line.split()[0] for line in p.stdout.splitlines()]
    assert "paper" in names and "paper-table1" in names
    assert len(names) == len(set(names))


def test_plot_writes_pngs(tmp_path):
    run_file = tmp_path / "p.npz"
    wmr("sim", "--scenario", "paper", "--duration", "2", "--out", str(run_file), "--quiet")
    p = wmr("plot", str(run_file), "--out", str(tmp_path / "plots"))
    names = sorted(q.name for q in (tmp_path / "plots").glob("*.png"))
    assert names == ["errors.png", "eso.png", "torques.png", "trajectory.png", "velocities.png"]
    for q in (tmp_path / "plots").glob("*.png"):
        data = q.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    assert p.stdout.count("wrote") == 5


def test_bad_scenario_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[scenario]\nextends = "paper"\n[controller.v]\nalpha3 = 1\n')
    p = wmr("sim", "--scenario", str(bad), check=False)
    assert p.returncode == 2
    assert f"{bad}: [controller.v] key 'alpha3' is unknown" in p.stderr
    p = wmr("sim", "--scenario", "nope", check=False)
    assert p.returncode == 2 and "unknown scenario 'nope'" in p.stderr


def test_corrupt_run_files_name_line_and_column(tmp_path):
    good = tmp_path / "g.csv"
    write_run(good, with_mode_names(run(_paper(), "f32", steps=5).robot(0)), "paper", "f32")
    lines = good.read_text().splitlines()
    fields = lines[3].split(",")
    fields[COLUMNS.index("ye")] = "1.2.3"
    bad = tmp_path / "b.csv"
    bad.write_text("\n".join(lines[:3] + [",".join(fields)] + lines[4:]) + "\n")
    with pytest.raises(RunFileError, match="line 4 column ye: '1.2.3' is not a number"):
        read_run(bad)
    bad.write_text("a,b,c\n1,2,3\n")
    with pytest.raises(RunFileError, match="header"):
        read_run(bad)
    p = wmr("plot", str(bad), "--out", str(tmp_path), check=False)
    assert p.returncode == 2 and "header" in p.stderr


def _paper():
    from wmrtrack.scenario import load_scenario
    return load_scenario("paper")


# ---- command-line conventions ----------------------------------------------------------

def test_version_is_the_package_and_the_firmware_version():
    import wmrtrack
    from wmrtrack.proto.messages import PROTO_VERSION
    from wmrtrack.version import firmware_code, firmware_text
    p = wmr("--version")
    assert p.stdout.split()[:4] == ["wmrtrack", wmrtrack.__version__, "(firmware", f"{wmrtrack.__version__},"]
    assert f"protocol {PROTO_VERSION}" in p.stdout
    # the 16-bit HELLO field round-trips, and refuses what it cannot hold
    assert firmware_text(firmware_code("0.1.0")) == "0.1.0" and firmware_text(firmware_code("63.31.31")) == "63.31.31"
    assert firmware_code("1.2.3") == (1 << 10) | (2 << 5) | 3
    for bad in ("1.2", "64.0.0", "0.32.0", "1.2.x"):
        with pytest.raises(ValueError):
            firmware_code(bad)


def _all_actions():
    import argparse

    from wmrtrack.cli import build_parser

    def walk(parser, name):
        for a in parser._actions:
            if isinstance(a, argparse._SubParsersAction):
                for sub, sp in a.choices.items():
                    yield from walk(sp, sub)
            else:
                yield name, a
    yield from walk(build_parser(), "wmrtrack")


def test_every_option_and_argument_has_help_text():
    missing = [f"{cmd} {'/'.join(a.option_strings) or a.dest}" for cmd, a in _all_actions()
               if not (a.help and a.help.strip())]
    assert not missing, f"options without --help text: {missing}"
    assert sum(1 for _ in _all_actions()) > 100        # the walk did reach every subcommand


def test_exit_codes_are_the_documented_ones(tmp_path):
    p = wmr("--help")
    assert "exit status:" in p.stdout and "  2    bad input or usage" in p.stdout
    assert wmr("scenarios").returncode == 0
    assert wmr("sim", "--scenario", "paper", "--bogus", check=False).returncode == 2             # usage
    assert wmr("sim", "--scenario", "paper", "--duration", "-1", check=False).returncode == 2    # bad input
    corrupt = tmp_path / "c.wmrcap"
    corrupt.write_bytes(b"not a capture")
    assert wmr("replay", str(corrupt), check=False).returncode == 2


def test_extends_resolves_relative_to_the_file_that_says_it(tmp_path, monkeypatch):
    d = tmp_path / "dir"
    (d / "sub").mkdir(parents=True)
    (d / "base.toml").write_text('[scenario]\nextends = "paper"\nname = "base"\nduration = 1.5\n')
    (d / "sub" / "child.toml").write_text('[scenario]\nextends = "../base.toml"\nname = "child"\n')
    (d / "child.toml").write_text('[scenario]\nextends = "base.toml"\nname = "child"\n')
    monkeypatch.chdir(tmp_path)            # not the folder of either file
    for child in ("dir/child.toml", "dir/sub/child.toml"):
        p = wmr("sim", "--scenario", child, "--json")
        assert json.loads(p.stdout)["metrics"]["steps"] == 150, child      # base's duration, 1.5 s
    (d / "orphan.toml").write_text('[scenario]\nextends = "gone.toml"\n')
    p = wmr("sim", "--scenario", "dir/orphan.toml", check=False)
    assert p.returncode == 2
    assert "dir/orphan.toml: [scenario] extends = 'gone.toml': scenario file dir/gone.toml does not exist" in p.stderr


def test_progress_bars_show_on_a_terminal_only(tmp_path):
    import os
    import pty
    p = wmr("sim", "--scenario", "paper", "--duration", "1", "--quiet")
    assert p.stderr == ""                                   # a pipe: no bar
    import fcntl
    import struct
    import termios
    primary, secondary = pty.openpty()
    fcntl.ioctl(secondary, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))     # a 100-column terminal
    proc = subprocess.run([str(WMRTRACK), "sim", "--scenario", "paper", "--duration", "1"], stdout=subprocess.DEVNULL,
                          stderr=secondary, timeout=120)
    os.close(secondary)
    seen = b""
    while True:
        try:
            chunk = os.read(primary, 65536)
        except OSError:
            break
        if not chunk:
            break
        seen += chunk
    os.close(primary)
    assert proc.returncode == 0
    assert b"sim paper" in seen and b"100/100" in seen, seen[-300:]


# ---- one grammar across the subcommands (issue 32 §4) -------------------------------------------------------

def test_a_typo_in_a_subcommands_option_is_told_by_that_subcommand_with_the_closest_option():
    for args in (("sim", "--scenario", "paper", "--durration", "5"), ("sim", "--durration", "5")):
        p = wmr(*args, check=False)
        assert p.returncode == 2
        assert p.stderr.startswith("usage: wmrtrack sim "), p.stderr          # the subcommand's usage
        assert "unrecognized option --durration (did you mean --duration?)" in p.stderr, p.stderr
    p = wmr("simm", check=False)
    assert p.returncode == 2 and "did you mean sim?" in p.stderr
    p = wmr("sim", "--scenario", "paper", "--controller", "dcll", check=False)
    assert p.returncode == 2 and "unknown controller 'dcll' (did you mean dcl?)" in p.stderr


def test_controller_is_one_or_a_list_everywhere_and_sweeps_old_spelling_is_an_alias():
    from wmrtrack.cli import build_parser
    ap = build_parser()
    new = ap.parse_args(["sweep", "--scenario", "paper", "--runs", "2", "--controller", "dcl,kin-pi"])
    old = ap.parse_args(["sweep", "--scenario", "paper", "--runs", "2", "--controllers", "dcl,kin-pi"])
    assert new.controller == old.controller == "dcl,kin-pi"
    p = wmr("sim", "--scenario", "paper", "--duration", "1", "--model", "c", "--controller", "dcl,kin-pi", "--json")
    both = json.loads(p.stdout)
    assert both["controllers"] == ["dcl", "kin-pi"] and set(both["metrics"]) == {"dcl", "kin-pi"}
    one = json.loads(wmr("sim", "--scenario", "paper", "--duration", "1", "--model", "c", "--controller", "kin-pi",
                         "--json").stdout)
    assert both["metrics"]["kin-pi"] == one["metrics"]                  # the same run, either way
    p = wmr("sim", "--scenario", "paper", "--controller", "dcl,kin-pi", "--out", "x.csv", check=False)
    assert p.returncode == 2 and "--out write" in p.stderr and "give one --controller" in p.stderr


def test_board_listen_takes_the_url_port_reaches_and_tcp_is_the_same_on_both_sides():
    import socket
    import time
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    srv = subprocess.Popen([str(WMRTRACK), "board", "--listen", f"socket://127.0.0.1:{port}"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert srv.stdout.readline().startswith("virtual board listening on socket://127.0.0.1:")
        for url in (f"socket://127.0.0.1:{port}", f"tcp://127.0.0.1:{port}"):
            for _ in range(50):
                p = wmr("hello", "--port", url, "--json", check=False)
                if p.returncode == 0:
                    break
                time.sleep(0.1)                  # (the previous client's session is still closing)
            assert p.returncode == 0, p.stderr
            assert json.loads(p.stdout)["proto_version"] >= 1
    finally:
        srv.terminate()
        srv.wait(timeout=10)


def test_scenarios_lines_up_its_columns():
    lines = wmr("scenarios").stdout.splitlines()
    assert len(lines) > 10
    names = [line.split()[0] for line in lines]
    starts = {line.index(" s  ") for line in lines}
    assert len(starts) == 1, lines                    # every duration column ends in the same place
    assert all(line[:max(map(len, names))].rstrip() == n for line, n in zip(lines, names))


def test_verbose_says_what_the_command_does_and_quiet_commands_stay_quiet(tmp_path):
    out = tmp_path / "run.csv"
    quiet = wmr("sim", "--scenario", "paper", "--duration", "0.2", "--model", "c", "--out", str(out), "--quiet")
    assert quiet.stderr == ""
    for args in (("-v", "sim"), ("sim", "-v")):               # before the command or after it
        p = wmr(*args, "--scenario", "paper", "--duration", "0.2", "--model", "c", "--out", str(out), "--quiet")
        assert f"wmrtrack: wrote {out} (" in p.stderr, p.stderr
    # a port opened, through logging (the standard module: a caller can route it)
    p = wmr("-v", "hello", "--port", "loop://", check=False)
    assert "wmrtrack: opening loop:// at 460800 baud" in p.stderr, p.stderr


def test_shell_completion_scripts_complete_the_commands_and_their_options(tmp_path):
    """`wmrtrack completion bash` sourced into a real bash completes what a user types;
    the zsh script is generated from the same parser and names the same options."""
    import shutil
    script = tmp_path / "wmrtrack.bash"
    script.write_text(wmr("completion", "bash").stdout)

    def complete(*words):
        line = " ".join(words)
        p = subprocess.run(["bash", "-c", f'source "{script}"; COMP_WORDS=({line}); COMP_CWORD={len(words) - 1}; '
                            f'COMP_LINE="{line}"; COMP_POINT=${{#COMP_LINE}}; _shtab_wmrtrack; '
                            'printf "%s\\n" "${COMPREPLY[@]}"'], capture_output=True, text=True, timeout=30)
        assert p.returncode == 0, p.stderr
        return p.stdout.split()
    assert shutil.which("bash")
    assert complete("wmrtrack", "si") == ["sim"]
    assert complete("wmrtrack", "sim", "--sce") == ["--scenario"]
    assert "--controller" in complete("wmrtrack", "hil", "--con")
    zsh = wmr("completion", "zsh").stdout
    assert zsh.startswith("#compdef wmrtrack") and "--scenario" in zsh and "--controller" in zsh
