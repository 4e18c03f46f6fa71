"""Same seed, same numbers: short runs of every algorithm against recorded metrics
(tests/fixtures/same_numbers.json): one record per (CPU signature, BLAS kernel) that wrote one.

A refactor that changes what a seed gives (another draw order, a different reduction, a lost
reward shift) fails here. On a machine that matches a record every value must be bit for bit the
same. Against a record of another CPU type or BLAS kernel (issue 15: OpenBLAS's per-CPU kernels
round differently; meps_dist/_blas.py pins one on x86-64), a top-b choice can flip after the
first update, so there the first iteration (no update has amplified anything yet) must agree to
1e-6 and later ones are not compared.

The Intel Xeon record was written at 287151f, before the architecture change of issue 14 and
before the BLAS pin (its kernel then unknown, "blas": null); the AMD EPYC one at the BLAS pin,
where the pinned kernel gives this machine's numbers unchanged (Zen's kernels are Haswell's).

    python tests/test_same_numbers.py --write     # add or replace this machine's record
    python tests/test_same_numbers.py --compare   # which records this machine reproduces exactly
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
    "toy-meps-exact-M2": [
        "--algo",
        "meps",
        "--env",
        TOY,
        "--iterations",
        "3",
        "--set",
        "N=4",
        "--set",
        "b=2",
        "--set",
        "M=2",
        "--set",
        "entropy=exact",
        "--set",
        "step_scale=paper",
        *SMALL,
    ],
    "toy-ars-V1": [
        "--algo",
        "ars",
        "--env",
        TOY,
        "--iterations",
        "3",
        "--set",
        "variant=V1",
        "--set",
        "N=4",
        "--set",
        "b=4",
        *SMALL,
    ],
    "toy-ars-V2-t": ["--algo", "ars", "--env", TOY, "--iterations", "3", "--set", "N=4", "--set", "b=2", *SMALL],
    "toy-ves": ["--algo", "ves", "--env", TOY, "--iterations", "3", "--set", "N=4", *SMALL],
    "toy-cmaes": ["--algo", "cmaes", "--env", TOY, "--iterations", "3", *SMALL],
    "hopper-meps-paper": [
        "--algo",
        "meps",
        "--env",
        "Hopper-v5",
        "--preset",
        "paper",
        "--iterations",
        "2",
        "--set",
        "N=4",
        "--set",
        "b=2",
        "--set",
        "max_episode_steps=200",
        *SMALL,
    ],
    "hopper-ars-paper": [
        "--algo",
        "ars",
        "--env",
        "Hopper-v5",
        "--preset",
        "paper",
        "--iterations",
        "2",
        "--set",
        "N=4",
        "--set",
        "b=2",
        "--set",
        "max_episode_steps=200",
        *SMALL,
    ],
    "swimmer-ves-gymnasium": [
        "--algo",
        "ves",
        "--env",
        "Swimmer-v5",
        "--iterations",
        "2",
        "--set",
        "N=3",
        "--set",
        "max_episode_steps=100",
        "--set",
        "rollout_backend=gymnasium",
        *SMALL,
    ],
}


def cpu_signature() -> str:
    """The CPU model and its flags, hashed: equal on machines that round alike."""
    return cpu_info()["signature"]


def machine_key() -> dict:
    return {"cpu": cpu_signature(), "blas": cpu_info()["blas"]}


def run_case(name: str, logdir: Path) -> list[dict]:
    assert main(["train", *CASES[name], "--seed", "3", "--logdir", str(logdir), "--quiet"]) == 0
    return [{k: v for k, v in row.items() if k not in WALL_CLOCK_FIELDS} for row in read_metrics(logdir)]


def _close(a, b) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        return math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-9)
    return a == b


def records() -> list[dict]:
    return json.loads(FIXTURE.read_text())["records"]


@pytest.mark.parametrize("name", sorted(CASES))
def test_a_seed_gives_the_recorded_metrics(name, tmp_path):
    rows = run_case(name, tmp_path / name)
    key = machine_key()
    for record in records():
        expected = record["cases"][name]
        assert [r["iteration"] for r in rows] == [r["iteration"] for r in expected]
        if {"cpu": record["cpu"], "blas": record["blas"]} == key:
            assert rows == expected, f"not the numbers recorded on this machine type ({key})"
        else:  # another CPU type or BLAS kernel: the first iteration only, to rounding
            first, recorded = rows[0], expected[0]
            assert set(first) == set(recorded)
            differ = {k: (first[k], recorded[k]) for k in recorded if not _close(first[k], recorded[k])}
            assert not differ, (record["cpu"], differ)


if __name__ == "__main__" and sys.argv[1:] in (["--write"], ["--compare"]):
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        cases = {name: run_case(name, Path(tmp) / name) for name in sorted(CASES)}
    key = machine_key()
    if sys.argv[1] == "--compare":
        for record in records():
            exact = [name for name in sorted(CASES) if cases[name] == record["cases"][name]]
            print(
                f"{record['cpu']}, BLAS {record['blas']}: {len(exact)} of {len(CASES)} cases bit-identical here "
                f"({key['cpu']}, BLAS {key['blas']}){': ' + ', '.join(exact) if exact else ''}"
            )
    else:
        kept = [r for r in records() if {"cpu": r["cpu"], "blas": r["blas"]} != key] if FIXTURE.exists() else []
        FIXTURE.write_text(json.dumps({"records": [*kept, {**key, "cases": cases}]}, indent=1) + "\n")
        print(f"wrote {FIXTURE}: {len(kept) + 1} records")
