"""The Python API (`meps_dist.train`) and the layout it rests on: the library runs without Ray."""

import ast
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

import meps_dist
from meps_dist_cli.cli import main
from meps_dist.engine.learner import WALL_CLOCK_FIELDS
from meps_dist.engine.run_dir import read_metrics
from meps_dist.errors import ConfigError, LogdirError

ROOT = Path(__file__).resolve().parent.parent
TOY = "meps_dist/LinearTarget-v0"


def numbers(rows):
    return [{k: v for k, v in row.items() if k not in WALL_CLOCK_FIELDS} for row in rows]


def test_train_returns_the_run_and_matches_the_command_line(tmp_path):
    seen = []
    result = meps_dist.train(
        "meps",
        TOY,
        seed=4,
        iterations=3,
        logdir=str(tmp_path / "api"),
        N=4,
        b=2,
        noise_table_size=200_000,
        alpha=0.05,
        on_metrics=seen.append,
    )
    assert result.finished and result.iterations == 3 and result.logdir == tmp_path / "api"
    assert [r["iteration"] for r in result.rows] == [1, 2, 3] and seen == result.rows
    assert result.final_eval == json.loads((tmp_path / "api" / "final_eval.json").read_text())
    config = json.loads((tmp_path / "api" / "config.json").read_text())
    assert config["algo"]["alpha"] == 0.05 and config["algo"]["n_directions"] == 4

    assert (
        main(
            [
                "train",
                "--algo",
                "meps",
                "--env",
                TOY,
                "--seed",
                "4",
                "--iterations",
                "3",
                "--quiet",
                "--set",
                "N=4",
                "--set",
                "b=2",
                "--set",
                "noise_table_size=200000",
                "--set",
                "alpha=0.05",
                "--logdir",
                str(tmp_path / "cli"),
            ]
        )
        == 0
    )
    assert numbers(read_metrics(tmp_path / "cli")) == numbers(result.rows)  # one path, the same numbers


def test_bad_input_raises_an_error_that_says_what_to_change(tmp_path):
    with pytest.raises(ConfigError, match="top_b"):
        meps_dist.train("meps", TOY, iterations=1, logdir=str(tmp_path / "a"), N=4, b=8)
    with pytest.raises(ConfigError, match="unknown config key 'sigmaa'"):
        meps_dist.train("ars", TOY, iterations=1, logdir=str(tmp_path / "b"), sigmaa=0.1)
    meps_dist.train("ars", TOY, iterations=1, logdir=str(tmp_path / "c"), noise_table_size=200_000)
    with pytest.raises(LogdirError, match="overwrite"):
        meps_dist.train("ars", TOY, iterations=1, logdir=str(tmp_path / "c"))


def test_the_library_imports_and_trains_without_ray():
    code = (
        "import sys, tempfile, meps_dist\n"
        "with tempfile.TemporaryDirectory() as d:\n"
        f"    meps_dist.train('ars', {TOY!r}, iterations=2, logdir=d + '/r', noise_table_size=200_000)\n"
        "bad = sorted(m for m in sys.modules if m == 'ray' or m.startswith(('ray.', 'workers', 'meps_dist_cli')))\n"
        "assert not bad, bad\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr


def test_no_module_of_the_library_imports_ray_workers_or_the_cli():
    offenders = []
    # meps_dist/__main__.py is not the library: it is `python -m meps_dist`, the command line's other door
    for path in set((ROOT / "meps_dist").rglob("*.py")) - {ROOT / "meps_dist" / "__main__.py"}:
        for node in ast.walk(ast.parse(path.read_text())):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
                if isinstance(node, ast.ImportFrom)
                else []
            )
            offenders += [
                f"{path.relative_to(ROOT)}: {n}"
                for n in names
                if n.split(".")[0] in ("ray", "workers", "meps_dist_cli")
            ]
    assert not offenders, offenders


# The library's layers, lowest first: a module imports only from its own folder and lower layers.
LAYERS = [
    {"errors", "_blas"},
    {"fields", "envs", "observe"},
    {"core"},
    {"algorithms"},
    {"config"},
    {"engine"},
    {"__init__", "__main__"},
]


def test_every_import_in_the_library_points_down_its_layers():
    layer = {unit: depth for depth, units in enumerate(LAYERS) for unit in units}
    upward = []
    for path in (ROOT / "meps_dist").rglob("*.py"):
        parts = path.relative_to(ROOT / "meps_dist").parts
        unit = parts[0].removesuffix(".py")
        for node in ast.walk(ast.parse(path.read_text())):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else ([node.module or ""] if isinstance(node, ast.ImportFrom) and node.level == 0 else [])
            )
            for name in names:
                target = name.split(".")[1] if name.startswith("meps_dist.") else None
                if target and target != unit and layer[target] >= layer[unit]:
                    upward.append(f"{path.relative_to(ROOT)} imports {name}")
    assert not upward, upward
    assert {p.stem if p.suffix else p.name for p in (ROOT / "meps_dist").iterdir() if p.name != "__pycache__"} == set(
        layer
    )


def test_no_experiment_reaches_into_a_private_name_of_the_package():
    """experiments/ uses the package's public seams (a `_name` may change under it): no import of
    a private name, no private attribute of a module it imports, no private attribute of a
    learner or an executor (the names these scripts give them)."""
    ours = ("meps_dist", "meps_dist_cli", "workers")
    offenders = []
    for path in sorted((ROOT / "experiments").rglob("*.py")):
        tree = ast.parse(path.read_text())
        modules = {"learner", "executor", "session"}  # the package's objects, as the scripts name them
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] in ours:
                offenders += [
                    f"{path.name}: from {node.module} import {a.name}" for a in node.names if a.name.startswith("_")
                ]
                modules |= {a.asname or a.name for a in node.names}
            elif isinstance(node, ast.Import):
                modules |= {a.asname or a.name for a in node.names if a.name.split(".")[0] in ours}
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
                if isinstance(node.value, ast.Name) and node.value.id in modules:
                    offenders.append(f"{path.name}: {node.value.id}.{node.attr}")
    assert not offenders, offenders


def test_config_json_records_the_cpus_and_a_mixed_cluster_is_warned_of(tmp_path, monkeypatch):
    from meps_dist.core.machine import cpu_info, mixed_cpus
    from meps_dist.engine import run as run_module

    result = meps_dist.train("ars", TOY, iterations=1, logdir=str(tmp_path / "one"), noise_table_size=200_000)
    config = json.loads((result.logdir / "config.json").read_text())
    machine = config["machine"]
    # and the code: the commit of the checkout the tests run from (a reproduction's runs name theirs)
    head = subprocess.run(
        ["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=ROOT, check=True
    ).stdout.strip()
    assert config["source"]["commit"] == head and isinstance(config["source"]["dirty"], bool)
    assert machine["learner"] == cpu_info() and machine["workers"] == [
        {"name": "the serial executor", "cpu": cpu_info()}
    ]
    assert cpu_info()["model"] and cpu_info()["signature"].startswith(cpu_info()["model"])
    assert mixed_cpus([cpu_info(), cpu_info()]) is None

    other = {"model": "AMD EPYC 7B13", "flags": ["avx2", "fma"], "signature": "AMD EPYC 7B13 / 0123456789ab"}
    real_build = run_module.build_learner

    def two_kinds_of_workers(*args, **kwargs):  # as a cluster of two instance types reports itself
        learner = real_build(*args, **kwargs)
        learner.executor.worker_info = lambda: [
            {"name": "worker 0", "cpu": cpu_info()},
            {"name": "worker 1", "cpu": other},
        ]
        return learner

    monkeypatch.setattr(run_module, "build_learner", two_kinds_of_workers)
    said = []
    session = run_module.create("ars", TOY, None, ["noise_table_size=200000"], logdir=tmp_path / "mixed", iterations=1)
    run_module.train(session, say=said.append)
    warning = [line for line in said if "CPU types" in line]
    assert len(warning) == 1 and "AMD EPYC 7B13" in warning[0] and "use nodes of one CPU type" in warning[0]
    assert json.loads((tmp_path / "mixed" / "config.json").read_text())["machine"]["workers"][1]["cpu"] == other


@pytest.mark.parametrize(
    "address, ray_address, loopback",
    [
        (None, None, True),
        ("local", None, True),
        (None, "local", True),
        ("10.0.0.1:6379", None, False),
        (None, "10.0.0.1:6379", False),
        ("auto", None, False),
        # a head on this machine's loopback is joined there (Ray would rewrite the address to the host's)
        ("127.0.0.1:6379", None, True),
        (None, "localhost:6379", True),
        ("[::1]:6379", None, True),
        ("127.0.0.1:6379", "10.0.0.1:6379", False),
    ],
)
def test_a_local_cluster_stays_on_loopback_and_a_joined_one_keeps_its_address(
    monkeypatch, address, ray_address, loopback
):
    from workers.cluster import use_loopback_unless_joining

    monkeypatch.delenv("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", raising=False)
    if ray_address is None:
        monkeypatch.delenv("RAY_ADDRESS", raising=False)
    else:
        monkeypatch.setenv("RAY_ADDRESS", ray_address)
    use_loopback_unless_joining(address)
    assert (os.environ.get("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER") == "0") is loopback


@pytest.mark.parametrize(
    "env, imports_numpy_first, expected",
    [
        ({}, False, "pinned"),
        ({"OPENBLAS_CORETYPE": "Prescott"}, False, "Prescott"),
        ({}, True, "unset"),
    ],
)
def test_meps_dist_pins_one_blas_kernel_before_numpy_loads(env, imports_numpy_first, expected):
    from meps_dist._blas import KERNEL, _cpu_flags

    code = (
        "import os, sys; "
        + ("import numpy; " if imports_numpy_first else "")
        + "import meps_dist; from meps_dist.core.machine import cpu_info; "
        "print(os.environ.get('OPENBLAS_CORETYPE', 'unset'), cpu_info()['blas'])"
    )
    clean = {k: v for k, v in os.environ.items() if k != "OPENBLAS_CORETYPE"}
    out = subprocess.run(
        [sys.executable, "-c", code],
        env={**clean, **env},
        capture_output=True,
        text=True,
        timeout=60,
        cwd=Path(__file__).resolve().parent.parent,
    )
    assert out.returncode == 0, out.stderr
    coretype, running = out.stdout.split()
    if expected == "pinned":
        can = platform.machine() == "x86_64" and {"avx2", "fma"} <= _cpu_flags()
        assert coretype == (KERNEL if can else "unset")
        if can:
            assert running == KERNEL  # OpenBLAS runs the kernel asked for
    else:
        assert coretype == expected
