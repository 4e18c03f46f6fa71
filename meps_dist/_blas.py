"""One BLAS kernel on every x86-64 CPU, so that a seed means the same on Intel and AMD.

numpy's OpenBLAS picks its kernels by CPU at load time (DYNAMIC_ARCH): AVX-512 ones on a Xeon,
AVX2 ones on an EPYC, and the kernels round differently. Measured here (issue 15, a 2-core AMD
EPYC): forcing other kernels with OPENBLAS_CORETYPE changes what a seed gives, even on the toy
task, whose only arithmetic is numpy's; numpy's own SIMD level (NPY_DISABLE_CPU_FEATURES) does
not. So meps-dist asks OpenBLAS for its Haswell kernels (AVX2 and FMA, which every x86-64 server
CPU since 2013 has) before numpy is first imported. A user's own OPENBLAS_CORETYPE wins; a CPU
without AVX2 and FMA, another architecture, or a process that imported numpy before meps_dist
keep OpenBLAS's choice, and `meps_dist.core.machine.cpu_info()["blas"]` says which kernel runs.

This module imports nothing that loads numpy.
"""

from __future__ import annotations

import os
import platform
import sys

KERNEL = "Haswell"


def _cpu_flags() -> set[str]:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("flags"):
                    return set(line.partition(":")[2].split())
    except OSError:
        pass
    return set()


def pin_openblas_kernel() -> str | None:
    """Set OPENBLAS_CORETYPE=Haswell where it can take effect; returns what it set, or None."""
    if os.environ.get("OPENBLAS_CORETYPE") or "numpy" in sys.modules:
        return None
    if platform.machine().lower() not in ("x86_64", "amd64") or not {"avx2", "fma"} <= _cpu_flags():
        return None
    os.environ["OPENBLAS_CORETYPE"] = KERNEL
    return KERNEL
