"""Large CPU tensors on transparent huge pages and small ones kept by glibc: allocator
settings a drivelab process starts with when ``THP_MEM_ALLOC_ENABLE=1`` (off by default).

glibc serves every allocation above its mmap threshold (32 MB at most) with fresh pages from
the kernel, and in a virtual machine each 4 KB page's first touch is a costly fault: a copy
into a new 48 MB tensor ran at 1.3 GB/s here. Two settings remove most of those faults
(``python -m bench.hugepages``, docs/performance.md "Huge pages"):

- ``THP_MEM_ALLOC_ENABLE=1``: PyTorch's CPU allocator (c10's ``alloc_cpu``) aligns each
  tensor of 2 MB or more to 2 MB and madvises it for transparent huge pages, so a large
  tensor faults once per 2 MB (the same copy: 7-9 GB/s). c10 reads the variable once, at the
  first allocation, so it must be in the environment before the process starts (the
  processes a command starts inherit it).
- glibc's ``mallopt``: the mmap threshold pinned at its 32 MB ceiling and the heap trimmed
  only past 2 GB of free top, so the 2-32 MB tensors that the 2 MB alignment would
  otherwise send to fresh mappings are reused from the heap (0 faults a call against 512
  for a 3 MB tensor).

With the variable set, importing drivelab adds the second (``drivelab/__init__.py``). Off by
default: the page faults fall 20-50x and large tensors gain (sheeprl's Dreamer step 1.15x),
but the training loop at ``small`` gains only 1-4%, within one run's noise, for a change to
how every process allocates (docs/performance.md "Huge pages"). Where the C library is not
glibc the second is skipped; where the kernel has no transparent huge pages torch warns once
and the pages stay 4 KB.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
from pathlib import Path

#: the environment variable c10's CPU allocator reads
HUGE_PAGES_ENV = "THP_MEM_ALLOC_ENABLE"
#: the kernel's transparent-huge-page mode ("[madvise]" is the one selected)
THP_MODE = Path("/sys/kernel/mm/transparent_hugepage/enabled")
#: glibc's mallopt parameters (malloc.h) and the values set: the mmap threshold at glibc's
#: 64-bit ceiling (HEAP_MAX_SIZE / 2), and the largest trim threshold an int holds (2 GB of
#: free heap top before glibc gives any back)
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
MMAP_THRESHOLD = 32 * 1024 * 1024
TRIM_THRESHOLD = 2**31 - 1


def enable_huge_pages() -> bool:
    """glibc's heap kept beside torch's huge pages where the environment asks for them
    (``THP_MEM_ALLOC_ENABLE=1``); whether it does."""
    if os.environ.get(HUGE_PAGES_ENV) != "1":
        return False
    keep_heap()
    return True


def keep_heap() -> bool:
    """glibc's mallopt: allocations under 32 MB from the heap, never trimmed; False where the
    C library is not glibc (or refuses)."""
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError, TypeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    ok = mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
    return bool(ok and mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1)


def kernel_mode() -> str | None:
    """The kernel's selected transparent-huge-page mode (always, madvise, never), None where
    the kernel does not say."""
    try:
        text = THP_MODE.read_text()
    except OSError:
        return None
    start, end = text.find("["), text.find("]")
    return text[start + 1 : end] if 0 <= start < end else None
