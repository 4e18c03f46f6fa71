"""Config fields with their documentation, and the checks that name a field and its allowed range:
what every config dataclass (the run's, each algorithm's) is built from."""

from __future__ import annotations

from dataclasses import field
from typing import Any

from meps_dist.errors import ConfigError


def doc_field(default: Any, doc: str) -> Any:
    """A dataclass field with its documentation attached."""
    return field(default=default, metadata={"doc": doc})


def require(ok: bool, name: str, value: Any, allowed: str) -> None:
    """Raise a ConfigError naming the field, its value and what is allowed, unless `ok`."""
    if not ok:
        raise ConfigError(f"{name} = {value!r} is out of range: {allowed}")


def require_top_b(n_directions: int, top_b: int) -> None:
    """N >= 1, 1 <= b <= N: the checks every top-b algorithm (MEPS, ARS) shares."""
    require(n_directions >= 1, "n_directions (N)", n_directions, "an integer >= 1")
    require(top_b >= 1, "top_b (b)", top_b, "an integer >= 1")
    require(
        top_b <= n_directions,
        "top_b (b)",
        top_b,
        f"<= n_directions (N) = {n_directions}: the update uses the best b of the N directions",
    )


def require_choice(name: str, value: Any, choices: tuple) -> None:
    require(value in choices, name, value, f"choose one of {', '.join(map(str, choices))}")
