"""The README's commands work as written: its first run and its Python examples run here (their
budgets are small), and every relative link of the README and docs/ points at a file that exists."""

import dataclasses
import os
import re
import shlex
from pathlib import Path

import pytest

from meps_dist_cli.cli import main

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()


def blocks_under(heading: str, language: str = "") -> list[str]:
    """The fenced code blocks of the README's section `heading`, in order."""
    section = README.split(f"\n## {heading}\n", 1)[1].split("\n## ", 1)[0]
    return re.findall(rf"```{language}\n(.*?)```", section, flags=re.S)


@pytest.fixture
def in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_the_first_run_runs_as_written(in_tmp, capsys):
    (block,) = blocks_under("A first run")
    commands = [line for line in block.splitlines() if line.startswith("meps-dist ")]
    assert len(commands) == 2
    for command in commands:
        assert main(shlex.split(command)[1:]) == 0, command
    out = capsys.readouterr().out
    assert "results: runs/first" in out and "episodes: 3  return:" in out


def test_the_python_examples_run_as_written(in_tmp, capsys):
    train, own_loop = blocks_under("From Python", "python")
    exec(compile(train, "README: From Python", "exec"), {})
    assert (in_tmp / "runs" / "api-ars" / "policy_final.npz").is_file()
    capsys.readouterr()
    exec(compile(own_loop, "README: a policy in your own loop", "exec"), {})
    printed = float(capsys.readouterr().out.split()[-1])
    # the user's loop scores the policy as the trainer's own engine does from the same reset seed
    from meps_dist.core.envs import make_env
    from meps_dist.core.messages import RolloutContext
    from meps_dist.core.noise import NoiseTable
    from meps_dist.core.rollout import run_jobs
    from meps_dist.core.sims import make_sims
    from meps_dist.engine.evaluation import load_policy
    from meps_dist.engine.learner import eval_jobs

    policy = load_policy(in_tmp / "runs" / "api-ars")
    job = dataclasses.replace(eval_jobs(0, 1)[0], env_seed=0)
    sims = make_sims(lambda: make_env(policy.env_id))
    context = RolloutContext(0, policy.mu, 0.0, policy.obs_mean, policy.obs_std, run_seed=0)
    (engine,) = run_jobs(sims, NoiseTable(0, 1), context, [job])
    sims.close()
    assert printed == pytest.approx(engine.env_return, rel=1e-9) and printed != 0.0


def test_every_relative_link_in_the_readme_and_docs_resolves():
    broken = []
    for doc in [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]:
        for target in re.findall(r"\]\(([^)\s]+)\)", doc.read_text()):
            path = target.split("#", 1)[0]
            if path and not re.match(r"^[a-z]+://", target) and not (doc.parent / path).exists():
                broken.append(f"{doc.relative_to(REPO)}: {target}")
    assert not broken, broken


def test_the_readme_is_a_guide_and_names_the_two_commands_first():
    lines = README.splitlines()
    assert len(lines) <= 300
    head = "\n".join(lines[:10])
    assert "make train" in head and "make test" in head
    for section in ("Install", "A first run", "Commands", "From Python", "On a Ray cluster"):
        assert f"\n## {section}\n" in README, section
    assert os.path.isfile(REPO / "LICENSE")
