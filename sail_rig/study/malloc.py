"""The C allocator's settings for a process that runs study blocks (glibc only).

Why: a Dask nanny starts its worker with ``MALLOC_TRIM_THRESHOLD_=65536`` (dask's
``distributed.nanny.pre-spawn-environ``, to hand freed memory back to the OS).  Setting
any of glibc's thresholds turns off its dynamic mmap threshold, so every numpy
temporary above 128 KiB is then mmapped and unmapped again, and the kernel zeroes
its pages afresh on every use: measured on a 4096-direction block, 7x the page faults
(495 000 against 72 000) and 1.5-2 s of system time against 0.7 s, which was the
whole of the 1.5-1.7x in-worker slowdown of issue 15's phase 1.

``tune_allocator()`` sets both thresholds explicitly (mallopt), the same in the
in-process loop and in every worker whatever its environment: temporaries up to
``MMAP_THRESHOLD`` come from the heap, and up to ``TRIM_THRESHOLD`` of free heap is
kept for the next block instead of being returned and faulted in again.  With the
block's work done in sub-batches (``estimators.CHUNK``) whose temporaries are a few
MiB, a block then takes almost no page faults at all.  The cost: a process keeps
the heap its largest block needed (about 120 MB) until it ends.  Elsewhere than
glibc (macOS, musl) nothing is changed and ``allocator_state()`` says so; nor with
``SAIL_RIG_STUDY_MALLOC=off`` in the environment of the process that runs the blocks.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

M_TRIM_THRESHOLD = -1  # glibc malloc.h
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 32 * 2**20  # glibc's own upper limit for the dynamic threshold (64-bit)
TRIM_THRESHOLD = 256 * 2**20

_state: dict = {}


def _libc():
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.gnu_get_libc_version.restype = ctypes.c_char_p
        libc.gnu_get_libc_version()  # glibc only (musl has mallopt as a no-op stub, no such function)
        return libc
    except (OSError, AttributeError):
        return None


def tune_allocator() -> str:
    """Set the thresholds once in this process (idempotent); a one-line description of the result."""
    pid = os.getpid()
    if _state.get("pid") == pid:  # a forked child re-applies (the settings are per process)
        return _state["text"]
    libc = _libc()
    if os.environ.get("SAIL_RIG_STUDY_MALLOC", "").lower() in ("off", "0", "no"):
        text = "unchanged (SAIL_RIG_STUDY_MALLOC=off)"
    elif libc is None:
        text = "unchanged (not glibc)"
    else:
        ok = (libc.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
              and libc.mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1)
        text = (f"glibc {libc.gnu_get_libc_version().decode()} mallopt: mmap threshold "
                f"{MMAP_THRESHOLD >> 20} MiB, trim threshold {TRIM_THRESHOLD >> 20} MiB"
                if ok else "unchanged (mallopt refused)")
    _state.update(pid=pid, text=text)
    return text


def allocator_state() -> str:
    """What ``tune_allocator`` did in this process ("" before it ran)."""
    return _state.get("text", "") if _state.get("pid") == os.getpid() else ""
