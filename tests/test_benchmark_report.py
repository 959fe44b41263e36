"""How the benchmark scripts name the machine that timed them (``benchmarks/_report.py``)."""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks._report import cpu_name  # noqa: E402

ZEN5 = """processor\t: 0
vendor_id\t: AuthenticAMD
cpu family\t: 26
model\t\t: 2
model name\t: AMD EPYC
flags\t\t: fpu sse2 avx2 avx512f avx512_bf16

processor\t: 1
cpu family\t: 99
model\t\t: 9
model name\t: Another CPU
flags\t\t: fpu
"""


def test_the_cpu_is_named_with_its_family_model_and_vector_instructions():
    assert cpu_name(ZEN5) == "AMD EPYC (family 26, model 2; AVX-512, BF16)"
    avx2 = ZEN5.replace("cpu family\t: 26", "cpu family\t: 25").replace(" avx512f avx512_bf16", "")
    assert cpu_name(avx2) == "AMD EPYC (family 25, model 2; AVX2)"
    bare = "model name\t: Some CPU\nflags\t\t: fpu\n"  # no family line (not x86)
    assert cpu_name(bare) == "Some CPU (no AVX2)"
