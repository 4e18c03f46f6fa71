"""One update rule per module; the registry maps an algorithm's name to (config, strategy)."""

from __future__ import annotations

from meps_dist.algorithms.ars import ARS, ARSConfig
from meps_dist.algorithms.base import Strategy
from meps_dist.algorithms.cmaes import CMAES, CMAESConfig
from meps_dist.algorithms.meps import MEPS, MEPSConfig
from meps_dist.algorithms.ves import VES, VESConfig

ALGORITHMS: dict[str, tuple[type, type[Strategy]]] = {
    "meps": (MEPSConfig, MEPS),
    "ars": (ARSConfig, ARS),
    "ves": (VESConfig, VES),
    "cmaes": (CMAESConfig, CMAES),
}

__all__ = [
    "ALGORITHMS",
    "Strategy",
    "MEPS",
    "MEPSConfig",
    "ARS",
    "ARSConfig",
    "VES",
    "VESConfig",
    "CMAES",
    "CMAESConfig",
]
