"""`wmrtrack board --listen tcp://127.0.0.1:PORT`: the firmware application on the host
board (frames mode: each SENSOR_FRAME runs a step and is answered by a STEP_RESULT),
behind a TCP socket, so that `wmrtrack pil --port socket://...`, `wmrtrack capture` and a
user's own tools work with no hardware and no QEMU. Ticks run in real time (100 Hz), so
the link-loss failsafe fires after 0.5 s of silence while RUN, as on the board."""

from __future__ import annotations

import selectors
import socket
import sys
import time
from urllib.parse import urlparse

from .hostboard import HostBoard


def serve(listen: str, once: bool = False) -> int:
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
            _session(conn)
            if once:
                return 0
    except KeyboardInterrupt:
        return 0
    finally:
        srv.close()


def _session(conn: socket.socket) -> None:
    board = HostBoard(frames_drive=1, step_results=1, telemetry_every=0, heartbeat_every=0).boot()
    ffi, lib = board.ffi, board.lib
    buf = ffi.new("uint8_t[]", 65536)
    sel = selectors.DefaultSelector()
    sel.register(conn, selectors.EVENT_READ)
    next_tick = time.monotonic()
    try:
        while True:
            out = lib.host_link_pop(buf, 65536)
            if out:
                conn.sendall(bytes(ffi.buffer(buf, out)))
            timeout = max(0.0, next_tick - time.monotonic())
            if sel.select(timeout):
                data = conn.recv(4096)
                if not data:
                    return
                lib.host_link_push(data, len(data))
                lib.wmr_app_poll(board.app)
            if time.monotonic() >= next_tick:
                next_tick += 0.01
                lib.host_tick(10_000)
                lib.wmr_app_run_once(board.app)
    except (ConnectionError, OSError):
        return
    finally:
        sel.close()
        conn.close()
