"""`wmrtrack board --listen tcp://127.0.0.1:PORT` or `wmrtrack board --pty`: the
firmware application on the host board (booting in frames mode: each SENSOR_FRAME runs
a step and is answered by a STEP_RESULT), behind a TCP socket or a pseudo-terminal, so
that `wmrtrack pil`, `hello`, `run`, `capture`, a serial terminal or PlotJuggler's
serial plugin talk to it as to a real board, with no hardware and no QEMU. Ticks run in
real time (100 Hz), so the link-loss failsafe fires after the link timeout of silence
while RUN, as on the board.

On a socket each client gets a fresh boot and is dropped when silent; a pty is one
serial line: the board boots once and keeps its state while clients come and go, as a
flashed board does, and what it sends while nobody reads is lost once the line's
buffer is full (as on a UART nobody listens to)."""

from __future__ import annotations

import os
import secrets
import selectors
import socket
import sys
import time
from urllib.parse import urlparse

from ..golden.controller import Mode
from ..proto import codec
from ..proto.messages import ENUM_MEMBERS
from .host_app import HostApp

PERIPHERAL = ENUM_MEMBERS["peripheral"]


#: the application's link timeout (wmr_app_config_default): a client silent this long
#: while the board is not IDLE is dropped (the board faults link_lost after it in RUN)
LINK_TIMEOUT_S = 0.5
#: silence allowed while IDLE (a host reading HELLO, or thinking), so that no stranger
#: can hold the one connection of the board forever. Silence is the application's own
#: measure (link_age): only a valid frame, with a key only an authenticated one, ends it;
#: bytes that are no frame (a 0x00 every 2 s), and a stranger's unsigned HELLOs, do not.
IDLE_SILENCE_S = 3.0
PERIOD_S = 0.01


def open_pty(out) -> tuple[int, int]:
    """A new pseudo-terminal as a serial line (raw: no echo, no line editing, 8-bit clean;
    the master non-blocking), its path printed alone on a line of ``out``; (master,
    slave). The caller keeps the slave open, so the line stays up between clients."""
    import fcntl
    import tty
    master, slave = os.openpty()
    tty.setraw(slave)
    fcntl.fcntl(master, fcntl.F_SETFL, fcntl.fcntl(master, fcntl.F_GETFL) | os.O_NONBLOCK)
    print(os.ttyname(slave), file=out, flush=True)
    return master, slave


def serve_pty(key: bytes | None = None, out=sys.stdout, live=None) -> int:
    """Serve the board on a new pseudo-terminal until interrupted; its path goes alone on
    the first line of ``out``. ``live``: a live.LiveStream given every frame the board sends."""
    master, slave = open_pty(out)
    try:
        why = _session(_PtyLine(master), None, key, drop_silent=False, live=live)
        print(f"board stopped: {why}", file=sys.stderr, flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        os.close(master)
        os.close(slave)
    return 0


class _PtyLine:
    """The master side of the pty as the board's UART."""

    def __init__(self, fd: int):
        self.fd = fd

    def fileno(self) -> int:
        return self.fd

    def recv(self, n: int) -> bytes:
        try:
            return os.read(self.fd, n)
        except OSError:                 # nothing after all (EAGAIN)
            return None

    def sendall(self, data: bytes) -> None:
        try:
            os.write(self.fd, data)
        except (BlockingIOError, OSError):
            pass                        # the line's buffer is full: a UART does not wait

    def close(self) -> None:
        pass


def serve(listen: str, once: bool = False, key: bytes | None = None, live=None) -> int:
    """Serve clients one at a time, each session a fresh boot of the board; with ``key``
    provisioned (signing on: commands need a valid tag); ``live`` as serve_pty's."""
    url = urlparse(listen)
    try:
        port = url.port
    except ValueError:          # urlparse refuses a port beyond 65535 only when asked
        port = None
    # one spelling of an endpoint on both sides: what `--port socket://HOST:PORT` reaches
    # (pyserial's name for a TCP socket) is served by `--listen socket://HOST:PORT`, and
    # tcp:// means the same on both
    if url.scheme not in ("tcp", "socket") or not port:
        print(f"wmrtrack: error: --listen {listen}: expected tcp://HOST:PORT or socket://HOST:PORT with "
              f"1 <= PORT <= 65535", file=sys.stderr)
        return 2
    srv = socket.create_server((url.hostname or "127.0.0.1", port))
    print(f"virtual board listening on {listen}", flush=True)
    try:
        while True:
            conn, peer = srv.accept()
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            print(f"client {peer[0]}:{peer[1]} connected", flush=True)
            why = _session(conn, srv, key, live=live)
            print(f"client {peer[0]}:{peer[1]} {why}", flush=True)
            if once:
                return 0
    except KeyboardInterrupt:
        return 0
    finally:
        srv.close()


#: a refused client is told "busy" when it first sends (a host asks for HELLO) or after
#: this long, whichever comes first: not at once, as pyserial's socket:// discards what
#: arrived while it opened (reset_input_buffer), which was the LOG; then its socket is
#: kept, half-closed, until the client closes or REFUSED_LINGER_S has passed, for what
#: it sent to be read (closed with unread bytes, it would reset the connection, and the
#: client's kernel drop the LOG before the client read it)
REFUSED_ANSWER_S = 0.2
REFUSED_LINGER_S = 2.0
BUSY = "busy: another client is connected; refused"


class _Refused:
    """A second client while one is served (the board has one host: a takeover would let
    any peer on the port grab a running robot)."""

    def __init__(self, sock: socket.socket):
        now = time.monotonic()
        self.sock, self.answered = sock, False
        self.answer_at, self.close_at = now + REFUSED_ANSWER_S, now + REFUSED_LINGER_S
        sock.setblocking(False)

    def answer(self) -> None:
        if not self.answered:
            self.answered = True
            try:
                self.sock.sendall(codec.encode("LOG", {"level": 3, "text": BUSY}, 0))
                self.sock.shutdown(socket.SHUT_WR)
            except OSError:
                pass

    def readable(self) -> bool:
        """What the client sent read and dropped, answered; False once it has closed."""
        try:
            data = self.sock.recv(4096)
        except BlockingIOError:
            return True
        except OSError:
            return False
        self.answer()
        return bool(data)

    def due(self, now: float) -> bool:
        """Answered when its time came; False when it is to be closed."""
        if now >= self.answer_at:
            self.answer()
        return now < self.close_at


def _refuse(srv: socket.socket) -> _Refused:
    conn, peer = srv.accept()
    print(f"client {peer[0]}:{peer[1]} refused: another client is connected", flush=True)
    return _Refused(conn)


def _session(conn, srv: socket.socket | None, key: bytes | None = None, drop_silent: bool = True,
             live=None) -> str:
    """Serve one client (a socket, or the pty line) until it leaves or, with
    ``drop_silent``, stays silent past the link timeout; returns why the session ended.
    Bytes the board cannot take yet stay here (back-pressure), so nothing a client
    sends is dropped, a command behind a flood included."""
    board = HostApp(key, frames_drive=1, step_results=1, telemetry_every=0, heartbeat_every=10)
    board.lib.host_set_random(secrets.randbits(32))      # this boot's session, from the OS's generator
    # nothing feeds its IMU and encoders: a start with the board's sensors is refused
    board.lib.host_set_missing(PERIPHERAL["imu"] | PERIPHERAL["encoders"])
    board.boot()
    ffi, lib = board.ffi, board.lib
    buf = ffi.new("uint8_t[]", 65536)
    sel = selectors.DefaultSelector()
    sel.register(conn, selectors.EVENT_READ, "client")
    if srv is not None:
        sel.register(srv, selectors.EVENT_READ, "server")
    next_tick = time.monotonic()
    pending = b""
    splitter = codec.Splitter()

    def flush() -> None:
        out = lib.host_link_pop(buf, 65536)
        if out:
            data = bytes(ffi.buffer(buf, out))
            conn.sendall(data)
            if live is not None:
                for f in splitter.feed(data)[0]:
                    try:
                        live.message(codec.decode(f))
                    except codec.FrameError:       # the board's own frames decode; a view never stops it
                        pass

    try:
        while True:
            # the board works through what it was given: at most POLL_BYTES per poll
            for _ in range(64):             # 64 polls of <= 256 bytes send at most 64 frames: the ring holds them
                if pending:
                    taken = lib.host_link_push(pending, len(pending))
                    pending = pending[taken:]
                lib.wmr_app_poll(board.app)
                if not pending and not lib.host_link_rx_pending():
                    break
            flush()
            timeout = 0.0 if pending else max(0.0, next_tick - time.monotonic())
            for key, _ in sel.select(timeout):
                if key.data == "server":
                    refused = _refuse(srv)
                    sel.register(refused.sock, selectors.EVENT_READ, refused)
                    continue
                if isinstance(key.data, _Refused):
                    if not key.data.readable():
                        sel.unregister(key.fileobj)
                        key.fileobj.close()
                    continue
                data = conn.recv(65536)
                if data is None:
                    continue
                if not data:
                    return "left"
                pending += data
            now = time.monotonic()
            for key in list(sel.get_map().values()):
                if isinstance(key.data, _Refused) and not key.data.due(now):
                    sel.unregister(key.fileobj)
                    key.fileobj.close()
            if now >= next_tick:
                next_tick += 0.01
                lib.host_tick(10_000)
                lib.wmr_app_run_once(board.app)
            idle = board.app.ctx.mode == Mode.IDLE
            silent = board.app.link_age * PERIOD_S            # since the last frame the board admitted
            if drop_silent and silent > (IDLE_SILENCE_S if idle else LINK_TIMEOUT_S):
                lib.host_tick(10_000)
                lib.wmr_app_run_once(board.app)          # its link_lost, if it was running, goes out
                flush()
                return (f"dropped: silent for more than {IDLE_SILENCE_S:g} s while IDLE" if idle else
                        f"dropped: silent for more than the link timeout ({LINK_TIMEOUT_S:g} s) while RUN or FAULT")
    except (ConnectionError, OSError) as exc:
        return f"lost: {exc}"
    finally:
        for key in list(sel.get_map().values()):
            if isinstance(key.data, _Refused):
                key.data.answer()
                key.fileobj.close()
        sel.close()
        conn.close()
