"""What CPU a process runs on: recorded in config.json for the learner and every worker.

A seed fixes a run on one CPU type, and across types only as far as their code paths agree
(docs/reproducibility.md): OpenBLAS picks its kernels per CPU (meps_dist/_blas.py pins one on
x86-64, and "blas" says which kernel runs), and MuJoCo and libm may take paths of their own. A
cluster whose workers differ in CPU type or BLAS kernel can therefore give numbers that depend on
which worker ran which job; the trainer warns when it sees one.
"""

from __future__ import annotations

import ctypes
import hashlib
import platform
from functools import lru_cache
from pathlib import Path

# Instruction-set flags worth naming in config.json (the full set is hashed into the signature).
NOTABLE_FLAGS = (
    "sse4_2",
    "avx",
    "avx2",
    "fma",
    "avx512f",
    "avx512dq",
    "avx512bw",
    "avx512vl",
    "amx_tile",
    "asimd",
    "sve",
)


@lru_cache(maxsize=1)
def cpu_info() -> dict:
    """{"model", "flags" (the notable ones present), "signature" (model and a hash of every flag)}."""
    model = flags = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            key = key.strip()
            if key == "model name" and not model:
                model = value.strip()
            elif key in ("flags", "Features") and not flags:  # x86, arm64
                flags = value.strip()
    except OSError:  # not Linux
        pass
    model = model or platform.processor() or platform.machine()
    every = sorted(flags.split())
    digest = hashlib.sha256(" ".join(every).encode()).hexdigest()[:12]
    return {
        "model": model,
        "flags": [f for f in NOTABLE_FLAGS if f in every],
        "signature": f"{model} / {digest}",
        "blas": blas_kernel(),
    }


def blas_kernel() -> str | None:
    """The kernel set numpy's OpenBLAS runs here ("Haswell", "SkylakeX", "Zen", ...), or None."""
    try:
        import numpy

        libs = sorted((Path(numpy.__file__).parent.parent / "numpy.libs").glob("libscipy_openblas*.so*"))
        for lib in libs:
            dll = ctypes.CDLL(str(lib))  # the copy numpy loaded: dlopen hands back the same library
            for name in ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename", "openblas_get_corename"):
                corename = getattr(dll, name, None)
                if corename is not None:
                    corename.restype = ctypes.c_char_p
                    return corename().decode()
    except (OSError, AttributeError, ImportError):
        pass
    return None


def mixed_cpus(infos: list[dict]) -> str | None:
    """A warning when the workers' CPUs (cpu_info of each) are of more than one type, else None."""
    kinds = sorted(
        {info["signature"] + (f", BLAS {info['blas']}" if info.get("blas") else "") for info in infos if info}
    )
    if len(kinds) < 2:
        return None
    return (
        f"meps-dist: warning: the workers run on {len(kinds)} CPU types ({'; '.join(kinds)}). A seed gives the "
        f"same numbers only on one CPU type, so this run's numbers depend on which worker ran which job; "
        f"for a reproducible run, use nodes of one CPU type"
    )
