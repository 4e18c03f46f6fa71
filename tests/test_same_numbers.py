"""Same seed, same numbers: short runs of every algorithm against metrics recorded before the
architecture change of issue 14 (tests/fixtures/same_numbers.json, written at 287151f).

A refactor that changes what a seed gives (another draw order, a different reduction, a lost
reward shift) fails here. On the CPU that wrote the fixture every value must be bit for bit the
same. Another CPU type rounds MuJoCo and numpy's SIMD paths differently (issue 15), and a top-b
choice can then flip after the first update, so there the first iteration (no update has
amplified anything yet) must agree to 1e-6 and later ones are not compared.

Regenerate only for an intended change of numbers: python tests/test_same_numbers.py --write
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest

from meps_dist_cli.cli import main
from meps_dist.core.machine import cpu_info
from meps_dist.engine.learner import WALL_CLOCK_FIELDS
from meps_dist.engine.run_dir import read_metrics

FIXTURE = Path(__file__).parent / "fixtures" / "same_numbers.json"
TOY = "meps_dist/LinearTarget-v0"
SMALL = ["--set", "noise_table_size=200000"]

# name -> `meps-dist train` arguments (serial executor, the default)
CASES = {
    "toy-meps": ["--algo", "meps", "--env", TOY, "--iterations", "3", "--set", "N=4", "--set", "b=2", *SMALL],
    "toy-meps-exact-M2": ["--algo", "meps", "--env", TOY, "--iterations", "3", "--set", "N=4", "--set", "b=2",
                          "--set", "M=2", "--set", "entropy=exact", "--set", "step_scale=paper", *SMALL],
    "toy-ars-V1": ["--algo", "ars", "--env", TOY, "--iterations", "3", "--set", "variant=V1", "--set", "N=4", "--set", "b=4", *SMALL],
    "toy-ars-V2-t": ["--algo", "ars", "--env", TOY, "--iterations", "3", "--set", "N=4", "--set", "b=2", *SMALL],
    "toy-ves": ["--algo", "ves", "--env", TOY, "--iterations", "3", "--set", "N=4", *SMALL],
    "toy-cmaes": ["--algo", "cmaes", "--env", TOY, "--iterations", "3", *SMALL],
    "hopper-meps-paper": ["--algo", "meps", "--env", "Hopper-v5", "--preset", "paper", "--iterations", "2",
                          "--set", "N=4", "--set", "b=2", "--set", "max_episode_steps=200", *SMALL],
    "hopper-ars-paper": ["--algo", "ars", "--env", "Hopper-v5", "--preset", "paper", "--iterations", "2",
                         "--set", "N=4", "--set", "b=2", "--set", "max_episode_steps=200", *SMALL],
    "swimmer-ves-gymnasium": ["--algo", "ves", "--env", "Swimmer-v5", "--iterations", "2", "--set", "N=3",
                              "--set", "max_episode_steps=100", "--set", "rollout_backend=gymnasium", *SMALL],
}


def cpu_signature() -> str:
    """The CPU model and its flags, hashed: equal on machines that round alike."""
    return cpu_info()["signature"]


def run_case(name: str, logdir: Path) -> list[dict]:
    assert main(["train", *CASES[name], "--seed", "3", "--logdir", str(logdir), "--quiet"]) == 0
    return [{k: v for k, v in row.items() if k not in WALL_CLOCK_FIELDS} for row in read_metrics(logdir)]


def _close(a, b) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        return math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-9)
    return a == b


@pytest.mark.parametrize("name", sorted(CASES))
def test_a_seed_gives_the_recorded_metrics(name, tmp_path):
    fixture = json.loads(FIXTURE.read_text())
    expected = fixture["cases"][name]
    rows = run_case(name, tmp_path / name)
    assert [r["iteration"] for r in rows] == [r["iteration"] for r in expected]
    if fixture["cpu"] == cpu_signature():
        assert rows == expected
    else:  # another CPU type: the first iteration only, to rounding
        first, recorded = rows[0], expected[0]
        assert set(first) == set(recorded)
        differ = {k: (first[k], recorded[k]) for k in recorded if not _close(first[k], recorded[k])}
        assert not differ, differ


if __name__ == "__main__" and sys.argv[1:] == ["--write"]:
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        cases = {name: run_case(name, Path(tmp) / name) for name in sorted(CASES)}
    FIXTURE.parent.mkdir(exist_ok=True)
    FIXTURE.write_text(json.dumps({"cpu": cpu_signature(), "cases": cases}, indent=1) + "\n")
    print(f"wrote {FIXTURE}")
