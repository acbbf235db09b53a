"""`wmrtrack board --listen tcp://127.0.0.1:PORT`: the firmware application on the host
board (frames mode: each SENSOR_FRAME runs a step and is answered by a STEP_RESULT),
behind a TCP socket, so that `wmrtrack pil --port socket://...`, `wmrtrack capture` and a
user's own tools work with no hardware and no QEMU. Ticks run in real time (100 Hz), so
the link-loss failsafe fires after 0.5 s of silence while RUN, as on the board."""

from __future__ import annotations

import secrets
import selectors
import socket
import sys
import time
from urllib.parse import urlparse

from .golden.controller import Mode
from .hostboard import HostBoard
from .proto import codec
from .proto.messages import ENUM_MEMBERS

PERIPHERAL = ENUM_MEMBERS["peripheral"]


#: the application's link timeout (wmr_app_config_default): a client silent this long
#: while the board is not IDLE is dropped (the board faults link_lost after it in RUN)
LINK_TIMEOUT_S = 0.5
#: silence allowed while IDLE (a host reading HELLO, or thinking), so that no stranger
#: can hold the one connection of the board forever
IDLE_SILENCE_S = 3.0


def serve(listen: str, once: bool = False, key: bytes | None = None) -> int:
    """Serve clients one at a time, each session a fresh boot of the board; with ``key``
    provisioned (signing on: commands need a valid tag)."""
    url = urlparse(listen)
    try:
        port = url.port
    except ValueError:          # urlparse refuses a port beyond 65535 only when asked
        port = None
    if url.scheme != "tcp" or not port:
        print(f"wmrtrack: error: --listen {listen}: expected tcp://HOST:PORT with 1 <= PORT <= 65535",
              file=sys.stderr)
        return 2
    srv = socket.create_server((url.hostname or "127.0.0.1", port))
    print(f"virtual board listening on {listen}", flush=True)
    try:
        while True:
            conn, peer = srv.accept()
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            print(f"client {peer[0]}:{peer[1]} connected", flush=True)
            why = _session(conn, srv, key)
            print(f"client {peer[0]}:{peer[1]} {why}", flush=True)
            if once:
                return 0
    except KeyboardInterrupt:
        return 0
    finally:
        srv.close()


def _refuse(srv: socket.socket) -> None:
    """A second client while one is served: told so in a LOG frame, then closed (the board
    has one host; a takeover would let any peer on the port grab a running robot)."""
    conn, peer = srv.accept()
    try:
        conn.sendall(codec.encode("LOG", {"level": 3, "text": "busy: another client is connected; refused"}, 0))
    except OSError:
        pass
    conn.close()
    print(f"client {peer[0]}:{peer[1]} refused: another client is connected", flush=True)


def _session(conn: socket.socket, srv: socket.socket, key: bytes | None = None) -> str:
    """Serve one client until it leaves or stays silent past the link timeout; returns why
    the session ended. Bytes the board cannot take yet stay here (TCP back-pressure), so
    nothing a client sends is dropped, a command behind a flood included."""
    board = HostBoard(key, frames_drive=1, step_results=1, telemetry_every=0, heartbeat_every=10)
    board.lib.host_set_random(secrets.randbits(32))      # this boot's session, from the OS's generator
    # nothing feeds its IMU and encoders: a start with the board's sensors is refused
    board.lib.host_set_missing(PERIPHERAL["imu"] | PERIPHERAL["encoders"])
    board.boot()
    ffi, lib = board.ffi, board.lib
    buf = ffi.new("uint8_t[]", 65536)
    sel = selectors.DefaultSelector()
    sel.register(conn, selectors.EVENT_READ, "client")
    sel.register(srv, selectors.EVENT_READ, "server")
    next_tick = time.monotonic()
    last_heard = time.monotonic()
    pending = b""

    def flush() -> None:
        out = lib.host_link_pop(buf, 65536)
        if out:
            conn.sendall(bytes(ffi.buffer(buf, out)))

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
                    _refuse(srv)
                    continue
                data = conn.recv(65536)
                if not data:
                    return "left"
                pending += data
                last_heard = time.monotonic()
            now = time.monotonic()
            if now >= next_tick:
                next_tick += 0.01
                lib.host_tick(10_000)
                lib.wmr_app_run_once(board.app)
            idle = board.app.ctx.mode == Mode.IDLE
            if now - last_heard > (IDLE_SILENCE_S if idle else LINK_TIMEOUT_S):
                lib.host_tick(10_000)
                lib.wmr_app_run_once(board.app)          # its link_lost, if it was running, goes out
                flush()
                return (f"dropped: silent for more than {IDLE_SILENCE_S:g} s while IDLE" if idle else
                        f"dropped: silent for more than the link timeout ({LINK_TIMEOUT_S:g} s) while RUN or FAULT")
    except (ConnectionError, OSError) as exc:
        return f"lost: {exc}"
    finally:
        sel.close()
        conn.close()
