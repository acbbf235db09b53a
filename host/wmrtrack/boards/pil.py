"""Processor-in-the-loop: the firmware image on an emulated Cortex-M4 (QEMU netduinoplus2)
or any board speaking the protocol, in closed loop with the host's plant.

Every period the host sends the plant's MEASURED_FRAME (or SENSOR_FRAME, for raw
sensors) and waits for the board's answer; the same frame goes through the C core on
the host (SIL) and the float32 golden model (MIL), and all three are compared bit for
bit. The board answers with a STEP_DIGEST (by default: a sixth of the bytes) or the
whole STEP_RESULT: a digest is compared with the digest of SIL's result, and where the
two differ the host asks for the board's whole STEP_RESULT (GET_STEP_RESULT), so a
mismatch is reported by its first step and field either way, and from there on every
step is fetched whole (the plant driven by the board's own outputs). QEMU runs with
``-icount shift=0`` (one instruction = 1 ns of virtual time), its USART1 on a loopback
TCP port, on one CPU, and is always stopped at the end.
"""

from __future__ import annotations

import logging
import os
import re
import secrets
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..analysis.compare import first_mismatch, rows_as_columns
from ..children import child_options, one_cpu
from ..sil import REPO, load, make_config
from ..golden.controller import ALL_FIELDS, INT_FIELDS
from ..harness.closed_loop import run
from ..harness.lockstep import ControllerPair
from ..proto import codec
from ..proto.keys import KEYSTORE_ADDRESS, key_image
from ..proto.link import Link, LinkError
from ..proto.messages import ENUM_MEMBERS
from ..scenario import Scenario
from .capture import CaptureWriter
from .cframes import values_from_c
from .profiling import QEMU_LOG_ITEMS, Profile, Symbols, profile_trace, source_lines

#: the STM32F407 image `make firmware` builds: the one users flash, run on QEMU as it is
FIRMWARE_ELF = REPO / "build" / "firmware" / "wmrtrack.elf"


class PilError(RuntimeError):
    """The board did not answer as the protocol requires."""


#: a built image to run instead of building one (an installed package has no source tree)
FIRMWARE_ENV = "WMRTRACK_FIRMWARE"


def build_image(image: Path | None = None) -> Path:
    """The image to run: ``image`` (or ``$WMRTRACK_FIRMWARE``) when given, else the one
    `make firmware` builds in the source tree this package runs from (brought up to date
    first). An installed package has no source tree: it says how to get an image."""
    given = image or os.environ.get(FIRMWARE_ENV)
    if given:
        if not Path(given).is_file():
            raise PilError(f"firmware image {given} does not exist")
        return Path(given)
    if not (REPO / "Makefile").is_file() or not (REPO / "firmware").is_dir():
        raise PilError("this wmrtrack is installed without its source tree, so it cannot build the firmware image: "
                       "run `make firmware` in a checkout or an unpacked sdist (Debian packages gcc-arm-none-eabi "
                       f"libnewlib-arm-none-eabi), then pass --image PATH/build/firmware/wmrtrack.elf or set "
                       f"{FIRMWARE_ENV}")
    p = subprocess.run(["make", "-s", "-C", str(REPO), "firmware"], capture_output=True, text=True)
    if p.returncode != 0:
        raise PilError(f"building the firmware image failed:\n{p.stdout}{p.stderr}")
    return FIRMWARE_ELF


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


#: where the image looks for a launcher's session nonce (stm32f407.ld's launch_nonce,
#: checked there) and the magic that marks one (family.c)
LAUNCH_NONCE_ADDRESS = 0x2001_FFF4
LAUNCH_NONCE_MAGIC = 0x45434E4E


class Qemu:
    """qemu-system-arm running the image, its USART1 on a TCP port (waits for us); with
    gdb=True also its gdbstub on `gdb_port` (gdb_remote.GdbRemote, or
    `gdb-multiarch -ex "target remote :PORT" ELF`); with trace=FILE, QEMU's log of every
    access to the peripherals it does not model; with profile=FILE, its execution trace
    (profiling.profile_trace reads it); a fresh session nonce for the image each start
    unless launch_nonce=False."""

    def __init__(self, elf: Path, gdb: bool = False, key: bytes | None = None, trace: Path | None = None,
                 profile: Path | None = None, launch_nonce: bool = True):
        self.port = free_port()
        self.gdb_port = free_port() if gdb else None
        debug = ["-gdb", f"tcp:127.0.0.1:{self.gdb_port}"] if gdb else []
        if trace is not None:
            # every access to a peripheral QEMU does not model (TIM1, GPIO, RCC, I2C, ...),
            # one line each: what the image writes to the motor outputs, seen from outside
            debug += ["-d", "unimp", "-D", str(trace)]
        elif profile is not None:
            # every translation block and every execution of one: profiling.profile_trace
            debug += ["-d", QEMU_LOG_ITEMS, "-D", str(profile)]
        # with a key, its key sector where `make provision` writes it on the board (the
        # file lives as long as QEMU: it is read when the machine is built, and again on
        # each reset)
        self._tmp = tempfile.TemporaryDirectory() if key is not None else None
        if key is not None:
            image = Path(self._tmp.name) / "key.bin"
            image.write_bytes(key_image(key))
            debug += ["-device", f"loader,file={image},addr={KEYSTORE_ADDRESS:#x}"]
        # the session nonce the image takes where the chip has no RNG (netduinoplus2 has
        # none): a fresh one per start, which QEMU's loader writes again on every system
        # reset (the image mixes in its boot count); without it every boot of QEMU had
        # the same session, and a recorded session replayed (family.c, board_random32)
        # (launch_nonce=False: none, as a launcher that does not know the image would)
        if launch_nonce:
            debug += ["-device", f"loader,addr={LAUNCH_NONCE_ADDRESS:#x},data={LAUNCH_NONCE_MAGIC:#x},data-len=4",
                      "-device", f"loader,addr={LAUNCH_NONCE_ADDRESS + 4:#x},data={secrets.randbits(32):#x},"
                      "data-len=4"]
        argv = ["qemu-system-arm", "-M", "netduinoplus2", "-nographic", "-monitor", "none", "-icount", "shift=0",
                "-kernel", str(elf), "-serial", f"tcp:127.0.0.1:{self.port},server=on,wait=on,nodelay=on", *debug]
        # QEMU's USART takes a received byte per turn of its main loop, and each byte goes
        # from the main loop's thread to the vCPU's and back: on one CPU the two hand over
        # without waking an idle core, which halved a SENSOR_FRAME's round trip here
        # (docs/firmware.md)
        self.cpu = one_cpu()
        logging.getLogger("wmrtrack.qemu").info("starting %s (on CPU %s)", " ".join(argv), self.cpu)
        self.proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                     **child_options(cpu=self.cpu))
        self.url = f"socket://127.0.0.1:{self.port}"

    def wait_listening(self, timeout: float = 10.0) -> None:
        """Until QEMU listens on its port, without connecting (the first connection starts
        the guest, and its boot HELLO goes to it): the kernel's table of listening TCP
        sockets (/proc/net/tcp, state 0A). `board --qemu` prints its URL only then, so a
        client that connects at once is not refused."""
        want = f":{self.port:04X}"
        deadline = time.monotonic() + timeout
        while True:
            for table in ("/proc/net/tcp", "/proc/net/tcp6"):
                try:
                    rows = Path(table).read_text().splitlines()[1:]
                except OSError:
                    continue
                # sl local_address rem_address st ...: 0100007F:8D9B 00000000:0000 0A
                if any(r.split()[1].endswith(want) and r.split()[3] == "0A" for r in rows):
                    return
            if self.proc.poll() is not None:
                raise PilError(f"QEMU exited: {self.proc.stderr.read().decode(errors='replace')}")
            if time.monotonic() > deadline:
                raise PilError(f"QEMU did not listen on {self.url} within {timeout:g} s")
            time.sleep(0.02)

    def connect(self, timeout: float = 10.0, key: bytes | None = None, recorder=None) -> Link:
        """The Link to USART1: QEMU starts the guest when this first connection arrives."""
        import serial
        deadline = time.monotonic() + timeout
        while True:
            try:
                return Link(self.url, timeout=0.01, ack_timeout=2.0, key=key, recorder=recorder)
            except serial.SerialException:
                if self.proc.poll() is not None:
                    raise PilError(f"QEMU exited: {self.proc.stderr.read().decode(errors='replace')}") from None
                if time.monotonic() > deadline:
                    raise PilError(f"QEMU did not listen on {self.url}") from None
                time.sleep(0.05)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self._tmp is not None:
            self._tmp.cleanup()


class BoardController:
    """A board over the protocol, with the controller interface closed_loop.run uses;
    ``results`` "full" (a STEP_RESULT every step, what ``step`` returns) or "digest" (a
    STEP_DIGEST every step: ``digest``, and ``fetch`` for the whole result)."""

    def __init__(self, link: Link, timeout: float = 10.0, results: str = "full"):
        if results not in ("full", "digest"):
            raise ValueError(f"results must be 'full' or 'digest', not {results!r}")
        self.link, self.timeout, self.results = link, timeout, results
        self.cycles: list[int] = []
        self.cycles_total: list[int] = []
        self.calibration: tuple[int, int] | None = None

    def hello(self) -> codec.Message:
        """The board's HELLO: the one it sends at boot (QEMU, a TCP virtual board), else
        asked for (a running board: a robot, the pty board)."""
        m = self.link.hello(attempts=max(1, int(self.timeout)), wait=1.0, boot_wait=min(self.timeout, 1.0))
        if m is None:
            raise PilError(f"no HELLO from the board within {self.timeout:g} s")
        self.calibration = self._calibration()
        return m

    def _calibration(self) -> tuple[int, int] | None:
        """(instructions, counts) of the image's boot-time loop of known length, from
        its LOG "calibration: N instructions = M counts"; None from a board without one."""
        m = self.link.recv(0.5, match=lambda m: m.name == "LOG" and m.values["text"].startswith("calibration"))
        if m is None:
            return None
        found = re.match(r"calibration: (\d+) instructions = (\d+) counts", m.values["text"])
        return (int(found.group(1)), int(found.group(2))) if found else None

    def streams(self, link_timeout_ms: int = 2000) -> None:
        """Frames mode: each SENSOR_FRAME runs a step answered by a STEP_RESULT; no
        TELEMETRY (the host runs the plant), a HEARTBEAT every 10 periods. The link
        timeout is the longest the board allows (2 s): on QEMU the guest sleeps in WFI
        between frames, where emulated time follows real time, and the host's own
        pauses (its plant, its models, a busy machine) must not pass for a lost link."""
        self.link.command("SET_STREAMS", input=ENUM_MEMBERS["input"]["frames"],
                          step_results=ENUM_MEMBERS["step_results"][self.results], telemetry_every=0,
                          heartbeat_every=10, link_timeout_ms=link_timeout_ms)

    def configure(self, sc: Scenario) -> None:
        cfg = make_config(load(), sc.controller, sc.reference)
        self.link.command("SET_PARAMS", **values_from_c("SET_PARAMS", cfg))
        self.link.command("SET_TRAJECTORY", **values_from_c("SET_TRAJECTORY", cfg))

    def start(self, mask=None) -> np.ndarray:
        try:
            self.link.command("SET_MODE", mode=1)
            return np.array([True])
        except LinkError as exc:
            if "not ready" in str(exc):
                return np.array([False])
            raise

    def step(self, k: int, frame: dict, kind: str = "measured") -> dict[str, np.ndarray]:
        self.send_frame(k, frame, kind)
        return self.result(k)

    def send_frame(self, k: int, frame: dict, kind: str = "measured") -> None:
        """Step k's input to the board (its STEP_RESULT: ``result(k)``): a measured state
        as a MEASURED_FRAME (36 bytes on the wire), raw sensor values as a SENSOR_FRAME
        (65)."""
        if kind == "raw":
            values = codec.values("SENSOR_FRAME", k=k, kind=1)
            for f, a in frame.items():
                values["raw_" + f] = np.asarray(a).reshape(-1)[0]
            self.link.send("SENSOR_FRAME", **values)
        else:
            self.link.send("MEASURED_FRAME", k=k, **{f: np.asarray(a).reshape(-1)[0] for f, a in frame.items()})

    def result(self, k: int) -> dict[str, np.ndarray]:
        """The board's STEP_RESULT of step k, as the controller models' outputs."""
        m = self._recv("STEP_RESULT", k)
        self.cycles.append(m.values["cycles"])
        self.cycles_total.append(m.values["cycles_total"])
        return self._outputs(m)

    def digest(self, k: int) -> int:
        """The digest of step k's STEP_RESULT, from its STEP_DIGEST."""
        m = self._recv("STEP_DIGEST", k)
        self.cycles.append(m.values["cycles"])
        self.cycles_total.append(m.values["cycles_total"])
        return m.values["digest_hi"] << 32 | m.values["digest_lo"]

    def fetch(self, k: int) -> dict[str, np.ndarray]:
        """The whole STEP_RESULT of the last step, which must be k (GET_STEP_RESULT)."""
        self.link.command("GET_STEP_RESULT")
        return self._outputs(self._recv("STEP_RESULT", k))

    def _recv(self, name: str, k: int) -> codec.Message:
        m = self.link.recv(self.timeout, match=lambda m: m.name == name and m.values["k"] == k)
        if m is None:
            raise PilError(f"no {name} for step {k} within {self.timeout} s")
        return m

    @staticmethod
    def _outputs(m: codec.Message) -> dict[str, np.ndarray]:
        out = {}
        for f in ALL_FIELDS:
            v = m.values[f]
            out[f] = np.array([v], INT_FIELDS[f]) if f in INT_FIELDS else np.array([v], np.float32)
        return out


def sil_digest(k: int, sil: dict[str, np.ndarray]) -> int:
    """The digest a board's STEP_DIGEST carries for step k, had it computed ``sil``."""
    values = codec.values("STEP_RESULT", k=k)
    for f in ALL_FIELDS:
        values[f] = sil[f].reshape(-1)[0]
    return codec.step_result_digest(values)


class _Trio:
    """MIL-f32 and SIL (the lockstep pair) and the board, stepping on the same frames.
    With a digesting board a step whose digest equals SIL's is recorded as SIL's bits
    (which the digest says they are); the first that differs is fetched whole, and so
    is every step after it."""

    def __init__(self, sc: Scenario, board: BoardController):
        self.pair = ControllerPair(sc.controller, sc.reference, None)
        self.board = board
        self.rows = {"sil": [], "pil": []}
        self.digested = self.fetched = 0

    def start(self, mask=None):
        a = self.pair.start()
        b = self.board.start()
        if not np.array_equal(a, b):
            raise PilError(f"the board started {b}, the host models {a}")
        return a

    def step(self, k, frame, kind="measured"):
        # the host's two models step while the board does (its round trip is mostly the
        # emulated UART's latency): the frame goes out first
        self.board.send_frame(k, frame, kind)
        sil = {f: np.array(v, copy=True) for f, v in self.pair.step(k, frame, kind).items() if f in ALL_FIELDS}
        if self.board.results == "full":
            pil = self.board.result(k)
        elif self.board.digest(k) == sil_digest(k, sil) and not self.fetched:
            pil = sil
            self.digested += 1
        else:
            pil = self.board.fetch(k)
            self.fetched += 1
            if self.fetched == 1 and first_mismatch(pil, sil, ALL_FIELDS) is None:
                raise PilError(f"step {k}: the board's STEP_DIGEST differs from SIL's digest, but its whole "
                               f"STEP_RESULT equals SIL's: the two digests are not computed alike")
        self.rows["sil"].append(sil)
        self.rows["pil"].append(pil)
        return pil

    def mismatch(self):
        """The first (step, field) where the board's result differs from SIL's, or None."""
        if not self.rows["pil"]:
            return None
        cols = {name: rows_as_columns(rows, ALL_FIELDS) for name, rows in self.rows.items()}
        return first_mismatch(cols["sil"], cols["pil"], ALL_FIELDS)


@dataclass
class PilResult:
    steps: int
    fields: int
    mismatch: object
    lockstep: object
    cycles: list[int] = field(default_factory=list)
    cycles_total: list[int] = field(default_factory=list)
    seconds: float = 0.0
    simulated: float = 0.0
    calibration: tuple[int, int] | None = None
    profile: Profile | None = None
    results: str = "full"
    digested: int = 0               # steps PIL == SIL by their digests (results "digest")
    fetched: int = 0                # steps whose whole STEP_RESULT was fetched

    @property
    def ok(self) -> bool:
        return self.mismatch is None and self.lockstep.ok

    def lines(self) -> list[str]:
        if self.mismatch is not None:
            head = str(self.mismatch).replace("robot 0: ", "") + " (SIL != PIL)"
        elif not self.lockstep.ok:
            head = str(self.lockstep)
        else:
            head = f"bit-exact: {self.steps} steps x {self.fields} fields (PIL == SIL == MIL-f32)"
        out = [head]
        if self.results == "digest":
            out.append(f"PIL against SIL by 64-bit STEP_DIGESTs: {self.digested} steps equal by digest, "
                       f"{self.fetched} fetched whole (GET_STEP_RESULT) from the first that differed")
        out += cost_lines(self.calibration, self.cycles, self.cycles_total, "frame in, step, result out")
        if self.seconds:
            out.append(f"real-time factor {self.simulated / self.seconds:.2f} ({self.simulated:.1f} s simulated in "
                       f"{self.seconds:.1f} s)")
        if self.profile is not None:
            out.extend(self.profile.lines())
        return out


def cost_lines(calibration, cycles, cycles_total, period: str) -> list[str]:
    """The image's instrument (its loop of known length) and what its steps and periods
    cost in instructions, as the board's STEP_RESULTs or STEP_DIGESTs report them."""
    out = []
    if calibration:
        n, counts = calibration
        out.append(f"instrument: a {n}-instruction loop in the image reads {counts} counts "
                   f"({counts / n:.5f} per instruction)")
    run_cycles = [c for c in cycles if c]
    if run_cycles:
        c, t = np.array(run_cycles), np.array([x for x in cycles_total if x])
        out.append(f"instructions per core step: min {c.min()} median {int(np.median(c))} max {c.max()}")
        if t.size:
            out.append(f"instructions per firmware period ({period}): min {t.min()} "
                       f"median {int(np.median(t))} max {t.max()}")
    return out


def pil(sc: Scenario, steps: int | None = None, url: str | None = None, elf: Path | None = None,
        key: bytes | None = None, capture: Path | None = None, profile: Path | None = None,
        results: str = "digest") -> PilResult:
    """Run ``sc`` with the board in the loop: QEMU with the image (default), or the board at
    ``url`` (a pyserial URL: a real board, the virtual board); with ``key``, every frame
    signed (QEMU gets the key sector loaded, as provisioned); with ``capture``, both
    directions recorded there (`wmrtrack replay` re-runs it); with ``profile`` (QEMU
    only), the instructions per function from QEMU's execution trace written there as
    CSV and kept in the result (profiling.py); ``results`` "digest" (a STEP_DIGEST per
    step, the whole STEP_RESULT fetched where it differs from SIL's) or "full" (a
    STEP_RESULT per step)."""
    qemu = None
    t0 = time.monotonic()
    recorder = CaptureWriter.for_link(capture, url or "qemu", scenario=sc.name) if capture is not None else None
    try:
        if url is None:
            trace = None
            if profile is not None:
                tracedir = tempfile.TemporaryDirectory(prefix="wmrtrack-trace-")
                trace = Path(tracedir.name) / "qemu.log"
            qemu = Qemu(build_image(elf), key=key, profile=trace)
            link = qemu.connect(key=key, recorder=recorder)
        else:
            link = Link(url, timeout=0.01, ack_timeout=2.0, key=key, recorder=recorder)
        try:
            board = BoardController(link, results=results)
            board.hello()
            board.streams()
            board.configure(sc)
            link.command("GET_PARAMS")          # the configuration in force, for a capture's replay
            trio = _Trio(sc, board)
            rec = run(sc, "c", steps=steps, controller=trio, plant_backend="c")
        finally:
            link.close(linger=qemu is None)     # QEMU is stopped next: no reconnect to wait for
        result = PilResult(len(trio.rows["pil"]), len(ALL_FIELDS), trio.mismatch(), trio.pair.result(), board.cycles, board.cycles_total,
                           time.monotonic() - t0, rec.steps * sc.controller.Ts, board.calibration,
                           results=results, digested=trio.digested, fetched=trio.fetched)
        if profile is not None and qemu is not None:
            qemu.stop()                        # the log complete
            symbols = Symbols.from_elf(elf or FIRMWARE_ELF)
            result.profile = profile_trace(trace, symbols)
            source_lines(result.profile, symbols, elf or FIRMWARE_ELF)
            result.profile.firmware_step_counts = list(board.cycles)
            result.profile.write_csv(profile)
            tracedir.cleanup()
        return result
    finally:
        if qemu is not None:
            qemu.stop()
        if recorder is not None:
            recorder.close()
