"""What CPU a process runs on: recorded in config.json for the learner and every worker.

A seed fixes a run on one CPU type, not across types (README, Reproducibility): MuJoCo and numpy
take code paths of their own per instruction set, and round differently. A cluster whose workers
differ in CPU type therefore gives numbers that depend on which worker ran which job; the trainer
warns when it sees one.
"""

from __future__ import annotations

import hashlib
import platform
from functools import lru_cache
from pathlib import Path

# Instruction-set flags worth naming in config.json (the full set is hashed into the signature).
NOTABLE_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512dq", "avx512bw", "avx512vl", "amx_tile", "asimd", "sve")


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
    return {"model": model, "flags": [f for f in NOTABLE_FLAGS if f in every], "signature": f"{model} / {digest}"}


def mixed_cpus(infos: list[dict]) -> str | None:
    """A warning when the workers' CPUs (cpu_info of each) are of more than one type, else None."""
    kinds = sorted({info["signature"] for info in infos if info})
    if len(kinds) < 2:
        return None
    return (f"meps-dist: warning: the workers run on {len(kinds)} CPU types ({'; '.join(kinds)}). A seed gives the "
            f"same numbers only on one CPU type, so this run's numbers depend on which worker ran which job; "
            f"for a reproducible run, use nodes of one CPU type")
