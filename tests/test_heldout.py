"""The held-out reproduction's data and report (experiments/reproduction/heldout.py, PROTOCOL.md): the
verdict rules on made-up runs whose answers are known, the export's admission checks, and the
committed tables recomputed from the committed runs."""

import gzip
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "experiments" / "reproduction"))
import heldout  # noqa: E402

PROTOCOL_RUN = {
    "eval_every_steps": 50_000,
    "eval_episodes": 10,
    "eval_seeds": "per_evaluation",
    "final_eval_episodes": 100,
    "budget_steps": "training",
}


def record(spec, name, task, seed, final, evals=(0.0, 1.0, 2.0), budget=100_000, commit="abc", dirty=False):
    """A run's exported record with evaluations at 0, 50,000, ... training steps."""
    rows = [
        {"iteration": k + 1, "train_timesteps": (k + 1) * 50_000, "eval_return": value} for k, value in enumerate(evals)
    ]
    config = {
        "run": {"seed": seed, "env_id": task, "timesteps": budget, **PROTOCOL_RUN},
        "source": {"commit": commit, "dirty": dirty},
        "machine": {"learner": {"model": "AMD EPYC"}},
    }
    return {"spec": spec, "name": name, "config": config, "final_eval": {"eval_return": final}, "rows": rows}


def every_group(final_of):
    """Records for every group of the protocol: final_of(experiment, task, group, seed)."""
    out, seen = [], set()
    for (experiment, task, group), (spec, label) in heldout.GROUPS.items():
        for seed in heldout.SEEDS:
            name = f"{task}__{label}__s{seed}"
            if (spec, name) not in seen:
                seen.add((spec, name))
                out.append(record(spec, name, task, seed, final_of(experiment, task, group, seed)))
    return out


def verdicts(table):
    return {(c["claim"], c["part"], c["task"]): c["verdict"] for c in table["claims"]}


def test_the_rules_give_the_verdicts_the_protocol_states():
    def final(experiment, task, group, seed):
        if group == "meps":
            return 1000.0 + seed  # above every baseline, and less spread than any
        if group == "alpha=0.001":
            return [5.0, 30.0, 60.0, 90.0, 95.0][seed - 6]  # interleaved with ars: similar
        if group == "ars":
            return [10.0, 20.0, 50.0, 70.0, 99.0][seed - 6]
        return 10.0 * (seed - 5) * (1 + len(group)) / 2  # widely spread, below meps

    table = heldout.tables(every_group(final))
    v = verdicts(table)
    assert v[("1", "MEPS more stable than ars", "Swimmer-v5")] == "supported"
    assert v[("2", "MEPS above cmaes", "Ant-v5")] == "supported"
    assert v[("3", "cmaes above meps", "Swimmer-v5")] == "refuted"  # cmaes ends below meps
    assert v[("3", "cmaes poor against meps", "HalfCheetah-v5")] == "supported"
    assert v[("5", "alpha=0.001 similar to ars", "HalfCheetah-v5")] in ("supported", "undecided")
    # the group of alpha=0.1 is fig2's MEPS: the same five finals, counted once each
    groups = {(g["experiment"], g["task"], g["run"]): g for g in table["groups"]}
    assert (
        groups[("fig3-alpha", "HalfCheetah-v5", "alpha=0.1")]["finals"]
        == groups[("fig2", "HalfCheetah-v5", "meps")]["finals"]
    )
    assert groups[("fig2", "Ant-v5", "meps")]["std"] == pytest.approx(np.std([1006, 1007, 1008, 1009, 1010], ddof=1))
    assert len(table["profiles"]) == 5 and table["profiles"][0]["tau"][-1] == 1.5


def test_the_verdict_rule_reads_intervals_strictly_and_similarity_refutes_first():
    assert heldout.verdict(0.51, 0.9, 0.5, True) == "supported" and heldout.verdict(0.5, 0.9, 0.5, True) == "undecided"
    assert heldout.verdict(0.1, 0.49, 0.5, True) == "refuted" and heldout.verdict(0.1, 0.49, 0.5, False) == "supported"
    assert heldout.verdict(math.nan, math.nan, 0.5, True) == "undecided (too few seeds)"
    assert heldout.similar_verdict(0.3, 0.7) == "supported" and heldout.similar_verdict(0.2, 0.7) == "undecided"
    assert heldout.similar_verdict(0.55, 0.7) == "refuted"  # inside the margin, but a difference is found


def test_too_few_seeds_leave_a_claim_undecided_and_instability_and_divergence_are_read_from_the_evaluations():
    records = [
        r
        for r in every_group(lambda e, t, g, s: float(s))
        if not r["name"].startswith("Ant-v5__ars__s") or r["name"].endswith(("s6", "s7"))
    ]
    v = verdicts(heldout.tables(records))
    assert v[("2", "MEPS above ars", "Ant-v5")] == "undecided (too few seeds)"
    run = heldout.to_run(record("s", "n", "Swimmer-v5", 6, 3.0, evals=(0.0, 9.0, 1.0, 5.0), budget=200_000))
    assert run.evals == ((0, 0.0), (50_000, 9.0), (100_000, 1.0), (150_000, 5.0))
    assert run.instability() == pytest.approx(np.std([1.0, 5.0], ddof=1))  # starts at or past 100,000
    assert run.last10 == pytest.approx(np.mean([0.0, 9.0, 1.0, 5.0]))
    falling = [
        heldout.to_run(record("s", f"n{s}", "HalfCheetah-v5", s, -100.0 - s, evals=(0.0, 5.0))) for s in heldout.SEEDS
    ]
    assert heldout.diverged(falling)["verdict"] == "supported"


def test_export_admits_only_the_protocols_runs_and_writes_the_same_bytes_twice(tmp_path):
    root, out = tmp_path / "root", tmp_path / "out"

    def logdir(name, **changes):
        rec = record("heldout-fig2", name, "Swimmer-v5", changes.pop("seed", 6), 1.0, **changes)
        path = root / "heldout-fig2" / name
        path.mkdir(parents=True)
        (path / "config.json").write_text(json.dumps(rec["config"]))
        (path / "final_eval.json").write_text(json.dumps(rec["final_eval"]))
        (path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rec["rows"]))
        return path

    logdir("Swimmer-v5__meps__s6")
    logdir("Swimmer-v5__meps__s7", seed=3)
    logdir("Swimmer-v5__meps__s8", dirty=True)
    logdir("Swimmer-v5__meps__s9", commit="other")
    (logdir("Swimmer-v5__meps__s10") / "final_eval.json").unlink()  # unfinished: not exported
    lines = heldout.export(root, out)
    assert len(lines) == 4 and lines[0].endswith("Swimmer-v5__meps__s6.json.gz")
    assert "seed 3 is not one of" in lines[1] and "source.dirty" in lines[2] and "commit other" in lines[3]
    first = (out / "heldout-fig2" / "Swimmer-v5__meps__s6.json.gz").read_bytes()
    heldout.export(root, out)
    assert (out / "heldout-fig2" / "Swimmer-v5__meps__s6.json.gz").read_bytes() == first
    (rec,) = heldout.load_records(out)
    assert rec["config"]["run"]["seed"] == 6 and len(rec["rows"]) == 3


def test_the_committed_runs_are_admissible_and_the_committed_tables_are_what_they_give():
    """Every exported run is one the protocol admits (seeds 6-10, one clean commit, one CPU type,
    its settings and budget); where the report's tables are committed, recomputing them from the
    committed runs gives every number again."""
    records = list(heldout.load_records())
    if records:
        commit, cpu = records[0]["config"]["source"]["commit"], records[0]["config"]["machine"]["learner"]["model"]
        assert all(heldout.admissible(r, commit, cpu) is None for r in records)
        assert all(r["spec"] in heldout.SPECS for r in records)
    committed = heldout.OUT / "tables.json"
    if not committed.is_file():
        assert not (heldout.OUT / "claims.md").exists()  # no verdict without its tables
        return
    expected = json.loads(committed.read_text())
    recomputed = json.loads(json.dumps(heldout.tables(records)))

    def close(a, b):
        if isinstance(a, dict):
            return a.keys() == b.keys() and all(close(a[k], b[k]) for k in a)
        if isinstance(a, list):
            return len(a) == len(b) and all(close(x, y) for x, y in zip(a, b))
        if isinstance(a, float) and isinstance(b, float):
            return (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, rel=1e-9, abs=1e-9)
        return a == b

    assert close(expected, recomputed)


def test_an_exported_file_is_gzip_of_sorted_json(tmp_path):
    rec = record("heldout-fig2", "Hopper-v5__ars__s6", "Hopper-v5", 6, 2.0)
    path = heldout.write_record(rec, tmp_path)
    with gzip.open(path, "rt") as fh:
        assert json.load(fh) == rec


def test_todo_names_the_runs_of_a_spec_not_exported_yet(tmp_path):
    rec = record("heldout-ant10m", "Ant-v5__meps__s6", "Ant-v5", 6, 1.0)
    heldout.write_record(rec, tmp_path)
    left = heldout.todo(REPO / "experiments" / "specs" / "heldout" / "ant10m.toml", tmp_path)
    names = left[1::2]
    assert left[0::2] == ["--only"] * 9 and "Ant-v5__meps__s6" not in names and "Ant-v5__ars__s10" in names
