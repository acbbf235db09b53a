"""A small client of the GDB remote serial protocol, for QEMU's gdbstub (`-gdb tcp:...`).

What a bring-up engineer does with a debugger, scripted: stop the emulated board, read
and write its memory and registers, set a breakpoint, continue until it is hit. The
tests use it to make faults really happen in the image QEMU runs (a corrupted program
counter, an interrupt without a handler) and to look at the outputs and the fault
record at the moment the handler requests its reset. Only these packets are used:
? m M g G Z0 z0 c D (https://sourceware.org/gdb/onlinedocs/gdb/Packets.html).
Registers are numbered as GDB's for ARM: r0-r12 0-12, sp 13, lr 14, pc 15.
"""

from __future__ import annotations

import socket
import struct
import time

PC = 15


class GdbError(RuntimeError):
    """The stub refused a packet, or did not answer in time."""


class GdbRemote:
    """One connection to a gdbstub. QEMU stops the guest when a debugger connects."""

    def __init__(self, host: str, port: int, timeout: float = 10.0):
        deadline = time.monotonic() + timeout
        while True:
            try:
                self.sock = socket.create_connection((host, port), timeout=timeout)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise GdbError(f"no gdbstub on {host}:{port}") from None
                time.sleep(0.05)
        self.timeout = timeout
        self.buf = b""
        # QEMU stops the guest on connection and may say so in a stop packet of its own
        # before any question: read those first, so that every reply below is its own.
        self._drain(0.3)
        self.stop_reply = self.request("?")

    # ---- packets ---------------------------------------------------------------------
    def _send(self, body: str) -> None:
        data = body.encode()
        self.sock.sendall(b"$" + data + b"#" + f"{sum(data) % 256:02x}".encode())

    def _read_packet(self, timeout: float) -> str:
        """The next packet's body (acknowledged); '+' acknowledgements are skipped."""
        self.sock.settimeout(timeout)
        while True:
            start = self.buf.find(b"$")
            if start >= 0:
                end = self.buf.find(b"#", start)
                if end >= 0 and len(self.buf) >= end + 3:
                    body, check = self.buf[start + 1:end], self.buf[end + 1:end + 3]
                    self.buf = self.buf[end + 3:]
                    if int(check, 16) != sum(body) % 256:
                        self.sock.sendall(b"-")
                        continue
                    self.sock.sendall(b"+")
                    return body.decode()
            try:
                chunk = self.sock.recv(4096)
            except socket.timeout:
                raise GdbError(f"no answer from the gdbstub within {timeout} s") from None
            if not chunk:
                raise GdbError("the gdbstub closed the connection")
            self.buf += chunk

    def _drain(self, quiet: float) -> None:
        try:
            while True:
                self._read_packet(quiet)
        except GdbError:
            pass

    def request(self, body: str, timeout: float | None = None) -> str:
        self._send(body)
        reply = self._read_packet(self.timeout if timeout is None else timeout)
        if reply.startswith("E") and len(reply) == 3:
            raise GdbError(f"packet {body[:20]!r} refused: {reply}")
        return reply

    # ---- memory and registers (little-endian target) ----------------------------------
    def read(self, addr: int, n: int) -> bytes:
        return bytes.fromhex(self.request(f"m{addr:x},{n:x}"))

    def read_u32(self, addr: int) -> int:
        return struct.unpack("<I", self.read(addr, 4))[0]

    def write(self, addr: int, data: bytes) -> None:
        if self.request(f"M{addr:x},{len(data):x}:{data.hex()}") != "OK":
            raise GdbError(f"memory write at {addr:#x} refused")

    def write_u32(self, addr: int, value: int) -> None:
        self.write(addr, struct.pack("<I", value & 0xFFFFFFFF))

    # QEMU answers p/P only to a client that fetched its target description, so the
    # registers go as the whole block of g/G: r0-r15 first, 4 bytes each.
    def read_register(self, n: int) -> int:
        block = bytes.fromhex(self.request("g"))
        return struct.unpack_from("<I", block, 4 * n)[0]

    def write_register(self, n: int, value: int) -> None:
        block = bytearray.fromhex(self.request("g"))
        struct.pack_into("<I", block, 4 * n, value & 0xFFFFFFFF)
        if self.request("G" + block.hex()) != "OK":
            raise GdbError(f"register {n} write refused")

    # ---- execution -------------------------------------------------------------------
    def break_at(self, addr: int) -> None:
        if self.request(f"Z0,{addr & ~1:x},2") != "OK":
            raise GdbError(f"breakpoint at {addr:#x} refused")

    def clear_break(self, addr: int) -> None:
        self.request(f"z0,{addr & ~1:x},2")

    def cont(self, timeout: float = 30.0) -> str:
        """Continue until the guest stops again (a breakpoint); the stop reply."""
        self._send("c")
        return self._read_packet(timeout)

    def detach(self) -> None:
        """Let the guest run on without a debugger, and close."""
        try:
            self._send("D")
            self._read_packet(self.timeout)
        finally:
            self.sock.close()
