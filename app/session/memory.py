"""The process's memory: glibc's allocator told to give large blocks back to the system.

glibc serves a block of 128 KiB or more by mmap, returned at free, until such a block is
freed: then it raises that threshold to the freed block's size (up to 32 MiB), and from
then on the per-step buffers of a session (torch's batches, the maps' images, the
recording's encodings) come from the heap, where what is freed stays resident behind what
is still held. A `train` then grew by about 130 kB a step; with the threshold fixed, RSS
was 280 MB lower at step 100 and grew half as fast (docs/experiments.md, 2026-12-22).
"""

from __future__ import annotations

import ctypes
import platform

M_MMAP_THRESHOLD = -3  # glibc's malloc.h
LARGE_BLOCK_BYTES = 128 * 1024  # glibc's default threshold, held there


def give_back_large_blocks() -> bool:
    """Fix glibc's mmap threshold (the dynamic raise off); False where it is not glibc."""
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    try:
        return ctypes.CDLL(None).mallopt(M_MMAP_THRESHOLD, LARGE_BLOCK_BYTES) == 1
    except (OSError, AttributeError):
        return False
