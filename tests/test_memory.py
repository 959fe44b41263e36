"""The allocator settings of training: freed blocks are reused, not faulted in again."""

from __future__ import annotations

import subprocess
import sys

import pytest

PROBE = """
import resource
import numpy as np

def faults(n=10):
    start = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(n):
        blocks = [np.ones(1 << 21, dtype=np.float32) for _ in range(4)]  # 4 x 8 MB, written
        del blocks
    return (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - start) / n

faults(2)
before = faults()
from algorithms.memory import keep_freed_memory
applied = keep_freed_memory()
faults(2)
print(before, faults(), applied, keep_freed_memory())
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_freed_blocks_are_reused_without_page_faults():
    # a fresh process: the settings last for the whole process once applied
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, check=True).stdout.split()
    before, after = float(out[0]), float(out[1])
    assert out[2:] == ["True", "True"]  # applied, and a second call says it still is
    assert before > 1000  # 32 MB freed and allocated again: pages handed back and faulted in anew
    assert after < 0.05 * before
