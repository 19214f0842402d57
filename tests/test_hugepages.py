"""drivelab.hugepages: with THP_MEM_ALLOC_ENABLE=1 a large tensor lies on huge pages and
importing drivelab keeps glibc's heap for the smaller ones; without it, neither."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from drivelab import hugepages
from drivelab.hugepages import HUGE_PAGES_ENV, kernel_mode

#: in a fresh process: drivelab first (as every command imports it), then a 64 MB tensor,
#: touched; prints the variable and the process's AnonHugePages (kB) before and after
PROBE = """
import os, drivelab, torch
def huge():
    for line in open("/proc/self/smaps_rollup"):
        if line.startswith("AnonHugePages"):
            return int(line.split()[1])
before = huge()
x = torch.ones(16 * 1024 * 1024)
print(os.environ.get("THP_MEM_ALLOC_ENABLE"), before, huge())
"""
#: in a fresh process: drivelab, then a new 3 MB tensor; prints the name of the mapping its
#: memory lies in ("[heap]": glibc's heap; "-": an anonymous mapping of its own)
WHERE = """
import drivelab, torch
y = torch.ones(768 * 1024) * 2
address = y.data_ptr()
for line in open("/proc/self/maps"):
    fields = line.split()
    low, high = (int(v, 16) for v in fields[0].split("-"))
    if low <= address < high:
        print(fields[5] if len(fields) > 5 else "-")
"""


def run(code: str, value: str | None) -> str:
    env = {k: v for k, v in os.environ.items() if k != HUGE_PAGES_ENV}
    if value is not None:
        env[HUGE_PAGES_ENV] = value
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    return out.stdout


def probe(value: str | None) -> tuple[str, int, int]:
    flag, before, after = run(PROBE, value).split()
    return flag, int(before), int(after)


def test_the_kernel_mode_is_the_bracketed_one(tmp_path, monkeypatch):
    mode = tmp_path / "enabled"
    mode.write_text("always [madvise] never\n")
    monkeypatch.setattr(hugepages, "THP_MODE", mode)
    assert kernel_mode() == "madvise"
    mode.write_text("garbage\n")
    assert kernel_mode() is None
    monkeypatch.setattr(hugepages, "THP_MODE", tmp_path / "missing")
    assert kernel_mode() is None


def test_the_heap_is_kept_only_where_huge_pages_are_asked_for(monkeypatch):
    kept = []
    monkeypatch.setattr(hugepages, "keep_heap", lambda: kept.append(1) or True)
    monkeypatch.delenv(HUGE_PAGES_ENV, raising=False)
    assert hugepages.enable_huge_pages() is False and HUGE_PAGES_ENV not in os.environ
    monkeypatch.setenv(HUGE_PAGES_ENV, "0")
    assert hugepages.enable_huge_pages() is False and not kept  # glibc's defaults
    monkeypatch.setenv(HUGE_PAGES_ENV, "1")
    assert hugepages.enable_huge_pages() is True and kept == [1]


@pytest.mark.skipif(
    not os.path.exists("/proc/self/maps") or not os.confstr("CS_GNU_LIBC_VERSION"),
    reason="mallopt is glibc's, and /proc/self/maps Linux's",
)
def test_tensors_under_32_mb_come_from_the_heap():
    """With THP_MEM_ALLOC_ENABLE=1 the 2 MB alignment alone sent every 3 MB tensor to a fresh
    mapping of its own, all of its pages faulted in again on each allocation; drivelab's
    mallopt keeps such tensors in glibc's heap, where a freed one's memory serves the next."""
    assert hugepages.keep_heap() is True
    assert run(WHERE, "1").split() == ["[heap]"]
    assert run(WHERE, None).split() == ["-"]  # glibc's defaults: its own mapping


@pytest.mark.skipif(
    kernel_mode() not in ("always", "madvise") or not os.path.exists("/proc/self/smaps_rollup"),
    reason="the kernel offers no transparent huge pages here",
)
def test_a_large_tensor_lies_on_huge_pages_where_asked_for():
    flag, before, after = probe("1")
    assert flag == "1" and after - before >= 32 * 1024  # most of the 64 MB in 2 MB pages
    if kernel_mode() == "madvise":  # only madvised memory gets huge pages: the default
        flag, before, after = probe(None)
        assert flag == "None" and after - before < 4 * 1024
