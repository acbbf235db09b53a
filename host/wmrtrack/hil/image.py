"""The image the virtual HIL runs: an STM32F407 ELF's loadable bytes and its function
symbols (pyelftools), checked to be one."""

from __future__ import annotations

import bisect
import hashlib
import struct
from dataclasses import dataclass
from pathlib import Path

from .bus import FLASH_BASE, FLASH_SIZE


class ImageError(ValueError):
    """A file that is not an STM32F407 image (not an ELF, not ARM, nothing in its flash)."""


@dataclass
class Image:
    """An ELF's loadable bytes and its function symbols."""

    path: Path
    segments: list[tuple[int, bytes]]
    functions: list[tuple[int, int, str]]          # (address, size, name), sorted
    symbols: dict[str, int]

    @classmethod
    def load(cls, path: Path) -> "Image":
        from elftools.common.exceptions import ELFError
        from elftools.elf.elffile import ELFFile
        try:
            with open(path, "rb") as fh:
                elf = ELFFile(fh)
                if elf["e_machine"] != "EM_ARM" or elf.elfclass != 32:
                    raise ImageError(f"{path}: not a 32-bit ARM ELF ({elf['e_machine']}, ELF{elf.elfclass})")
                segments = [(seg["p_paddr"], seg.data()) for seg in elf.iter_segments()
                            if seg["p_type"] == "PT_LOAD" and seg["p_filesz"]]
                symtab = elf.get_section_by_name(".symtab")
                syms = list(symtab.iter_symbols()) if symtab is not None else []
        except (ELFError, struct.error) as exc:
            raise ImageError(f"{path}: not an ELF file ({exc})") from None
        functions = sorted((s["st_value"] & ~1, s["st_size"], s.name) for s in syms
                           if s["st_info"]["type"] == "STT_FUNC" and s.name)
        symbols = {s.name: s["st_value"] for s in syms if s.name}
        if not any(FLASH_BASE <= a < FLASH_BASE + FLASH_SIZE for a, _ in segments):
            raise ImageError(f"{path}: no segment in the STM32F407's flash (0x08000000): not an image for this board")
        return cls(Path(path), segments, functions, symbols)

    @property
    def digest(self) -> str:
        """sha256 of the loadable bytes and their addresses: which image this is."""
        h = hashlib.sha256()
        for address, data in self.segments:
            h.update(address.to_bytes(4, "little") + len(data).to_bytes(4, "little") + data)
        return h.hexdigest()

    def function_at(self, pc: int) -> str:
        """"name+0xoff" of the function holding pc, or "?"."""
        i = bisect.bisect_right(self.functions, (pc, 1 << 40, "")) - 1
        if i >= 0:
            addr, size, name = self.functions[i]
            if addr <= pc < addr + max(size, 2):
                return f"{name}+{pc - addr:#x}"
        return "?"
