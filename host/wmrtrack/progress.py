"""Progress of the long commands (`sim`, `lockstep`, `sweep`, `report`) on stderr.

One ``Progress`` per command; each stage of the work is a tqdm bar. The bars show only
on a terminal (tqdm's own test), never with ``--quiet``, so logs and pipes stay clean
and a library caller that passes nothing gets ``QUIET``, whose bars do nothing.
"""

from __future__ import annotations

import sys

from tqdm import tqdm


class Progress:
    def __init__(self, quiet: bool = False, stream=None):
        self.disable = True if quiet else None      # None: tqdm shows bars on a terminal only
        self.stream = stream

    def stage(self, desc: str, total: int, unit: str) -> tqdm:
        """A bar for one stage; use it as a context manager and ``update(n)`` it."""
        return tqdm(total=total, desc=desc, unit=unit, disable=self.disable, file=self.stream or sys.stderr,
                    dynamic_ncols=True, leave=True)


QUIET = Progress(quiet=True)
