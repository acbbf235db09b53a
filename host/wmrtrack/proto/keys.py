"""Signing keys: made by `wmrtrack keygen`, read by every command given `--key FILE`.

A key file is one line of 64 hex digits (32 random bytes from the OS's generator),
written with mode 0600 and never overwritten; a key file others can read is refused,
as ssh refuses such private keys. The board keeps its key in a flash sector of its own
(firmware/boards/family/stm32f4/keystore.h), written at flash time from the image
`key_image` makes (`wmrtrack keygen --image`, mode 0600 too: it holds the key; then
`make provision KEY_IMAGE=...`): no message can set, change or clear it.
"""

from __future__ import annotations

import os
import secrets
import stat
import struct
from pathlib import Path

import crc32c

from .codec import KEY

KEYSTORE_MAGIC = 0x59454B57            # "WKEY"
KEYSTORE_ADDRESS = 0x080E0000          # sector 11 of the STM32F407 (and QEMU's F405)


class KeyError_(ValueError):
    """A key file that cannot be used, and why."""


def generate() -> bytes:
    return secrets.token_bytes(KEY)


def write_key(path: Path, key: bytes, image: Path | None = None) -> None:
    """The key file and, given ``image``, the key sector's image (``key_image``): both
    hold the key, so both are written mode 0600 whatever the umask, neither over an
    existing file (both checked before either is written)."""
    for p in (path, image):
        if p is not None and p.exists():
            raise KeyError_(f"{p} exists: a key is never overwritten (remove it first if you mean it)")
    _write_private(path, (key.hex() + "\n").encode())
    if image is not None:
        _write_private(image, key_image(key))


def _write_private(path: Path, data: bytes) -> None:
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise KeyError_(f"{path} exists: a key is never overwritten (remove it first if you mean it)") from None
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def load_key(path: str | Path) -> bytes:
    path = Path(path)
    try:
        mode = path.stat().st_mode
        text = path.read_text().strip()
    except OSError as exc:
        raise KeyError_(f"key file {path}: {exc.strerror}") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise KeyError_(f"key file {path} is readable by others (mode {stat.S_IMODE(mode):04o}): chmod 600 {path}")
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise KeyError_(f"key file {path}: not hex digits") from None
    if len(key) != KEY:
        raise KeyError_(f"key file {path}: {len(key)} bytes, a key is {KEY} (64 hex digits)")
    return key


def key_image(key: bytes) -> bytes:
    """The keystore record the board reads at boot: magic | key | CRC-32C of both."""
    body = struct.pack("<I", KEYSTORE_MAGIC) + key
    return body + struct.pack("<I", crc32c.crc32c(body))
