"""Hyperparameter presets, keyed by preset name, algorithm and task family.

`paper`: for meps, ves and cmaes the MEPS paper's Tables II, III and IV; for ars the ARS paper's
per-task hyperparameters (Mania et al. 2018), which the MEPS paper says it used. Its meps values
read eq. 19 the way that reproduces Fig. 2 (PAPER_ENTROPY below); `paper-literal` is Table II
with eq. 19 as printed.
`authors`: what the MEPS authors' public scripts ran (shilx001/max_entropy_evolution_policy_search,
commit ce108ad, January 2020), for meps and their ARS baseline; `SOURCES` names the file of each.
The task family is the id without its version ("HalfCheetah-v5" -> "HalfCheetah"): the paper ran
the retired -v2 tasks, and v5 is their maintained successor.

A preset may also hold run settings (RunConfig fields such as obs_std_floor); resolve
routes each key to the config it belongs to.
"""

from __future__ import annotations

from typing import Any

from meps_dist.errors import ConfigError

PAPER_TASKS = ("HalfCheetah", "Swimmer", "Hopper", "Ant")


def _meps(lr, n, b, sigma, alpha, m, v):
    return dict(lr=lr, n_directions=n, top_b=b, sigma=sigma, alpha=alpha, n_draws=m, policy_std=v)


def _ves(lr, n, sigma, m):
    return dict(lr=lr, n_directions=n, sigma=sigma, n_rollouts=m)


def _cmaes(lr, population, initial, weight_decay):
    return dict(mean_lr=lr, population=population, sigma0=initial, weight_decay=weight_decay)


def _ars(variant, lr, n, b, sigma, shift):
    return dict(variant=variant, lr=lr, n_directions=n, top_b=b, sigma=sigma, reward_shift=shift)


def _meps_authors(lr, n, b, sigma, alpha, draws_divisor, v):
    """The authors' max_ent_ARS.py: the scalar entropy term log(v^2 s's) summed per step, the step
    lr / (b * 100) with a constant 100 in place of delta_R, and a normaliser whose variance is
    floored at 1e-2 (std >= 0.1). NOTE: their M-draw loop never resets `done`, so only the first
    draw runs, and G is divided by M: that is M = 1 with the step divided by 100 * M, which is how
    it is expressed here (`draws_divisor` is their M). Two behaviours are not replicated: their
    normaliser updates at every step inside the rollouts (ours is frozen within an iteration, which
    a seed that fixes a run at any worker count needs), and their Ant-v2 observes 111 numbers, v5's
    105."""
    return dict(
        lr=lr,
        n_directions=n,
        top_b=b,
        sigma=sigma,
        alpha=alpha,
        n_draws=1,
        policy_std=v,
        entropy="eq19_scalar",
        entropy_baseline="none",
        step_scale="fixed",
        fixed_delta_R=100.0 * draws_divisor,
        reward_shift=0.0,
        obs_std_floor=0.1,
    )


def _ars_authors(lr, n, b, sigma):
    """The authors' ARS.py: normalised observations, the top b directions, no survival-reward
    shift. NOTE: their delta_R is the std of all 2N returns, ours (as the ARS paper's code) that of
    the 2b kept; their normaliser also updates during the evaluation episode."""
    return dict(
        variant="V2-t" if b < n else "V2",
        lr=lr,
        n_directions=n,
        top_b=b,
        sigma=sigma,
        reward_shift=0.0,
        obs_std_floor=0.1,
    )


# MEPS paper, Table II
TABLE_II = {
    "HalfCheetah": _meps(0.02, 16, 8, 0.03, 0.1, 1, 0.01),
    "Swimmer": _meps(0.02, 4, 4, 0.035, 0.001, 2, 0.01),
    "Hopper": _meps(0.02, 16, 4, 0.03, 0.1, 2, 0.01),
    "Ant": _meps(0.015, 60, 20, 0.015, 0.1, 1, 0.01),
}

# The ARS paper's survival-reward shift per task (Mania et al. 2018), which fig2's ARS uses.
ARS_SHIFT = {"Swimmer": 0.0, "Hopper": 1.0, "HalfCheetah": 0.0, "Walker2d": 1.0, "Ant": 1.0, "Humanoid": 5.0}

# How `paper` reads eq. 19, chosen by measurement (docs/algorithm.md, experiments/REPRODUCTION.md): the term
# without the factor n, less its mean per step over the iteration (length-neutral), with the ARS
# paper's survival shift. Table II read literally (eq19, no baseline, no shift) learns to fall on
# Hopper and Ant; it is the `paper-literal` preset.
PAPER_ENTROPY = dict(entropy="eq19_scalar", entropy_baseline="iteration_mean")
LITERAL_ENTROPY = dict(entropy="eq19", entropy_baseline="none", reward_shift=0.0)

PRESETS: dict[str, dict[str, dict[str, dict[str, Any]]]] = {
    "paper": {
        # MEPS paper, Table II, with the entropy reading above (beyond Table II: the baseline and the shift)
        "meps": {
            family: {**values, **PAPER_ENTROPY, "reward_shift": ARS_SHIFT[family]}
            for family, values in TABLE_II.items()
        },
        # MEPS paper, Table III
        "ves": {
            "HalfCheetah": _ves(0.02, 32, 0.03, 1),
            "Swimmer": _ves(0.02, 8, 0.035, 2),
            "Hopper": _ves(0.02, 32, 0.03, 2),
            "Ant": _ves(0.015, 120, 0.015, 1),
        },
        # MEPS paper, Table IV (learning rate, individuals per iteration, initial variance, weight decay)
        "cmaes": {
            "HalfCheetah": _cmaes(0.02, 40, 1.0, 0.01),
            "Swimmer": _cmaes(0.02, 10, 0.5, 0.01),
            "Hopper": _cmaes(0.02, 10, 0.5, 0.01),
            "Ant": _cmaes(0.1, 120, 0.1, 0.01),
        },
        # ARS paper (Mania et al. 2018): variant, step size, N, b, nu, survival-reward shift
        "ars": {
            "Swimmer": _ars("V1", 0.02, 1, 1, 0.01, ARS_SHIFT["Swimmer"]),
            "Hopper": _ars("V2-t", 0.01, 8, 4, 0.025, ARS_SHIFT["Hopper"]),
            "HalfCheetah": _ars("V2-t", 0.02, 32, 4, 0.03, ARS_SHIFT["HalfCheetah"]),
            "Walker2d": _ars("V2-t", 0.03, 40, 30, 0.025, ARS_SHIFT["Walker2d"]),
            "Ant": _ars("V2-t", 0.015, 60, 20, 0.025, ARS_SHIFT["Ant"]),
            "Humanoid": _ars("V2", 0.02, 230, 230, 0.0075, ARS_SHIFT["Humanoid"]),
        },
    },
    "authors": {
        # lr, N, b, sigma, alpha, the script's M (see _meps_authors), v
        "meps": {
            "HalfCheetah": _meps_authors(0.01, 16, 8, 0.03, 1.0, 4, 0.02),
            "Swimmer": _meps_authors(0.02, 8, 4, 0.035, 0.01, 4, 0.01),
            "Hopper": _meps_authors(0.02, 16, 4, 0.03, 0.1, 1, 0.02),
            "Ant": _meps_authors(0.015, 40, 20, 0.03, 0.1, 2, 0.01),
        },
        # lr, N, b, sigma
        "ars": {
            "HalfCheetah": _ars_authors(0.03, 32, 4, 0.03),
            "Swimmer": _ars_authors(0.02, 1, 1, 0.01),
            "Hopper": _ars_authors(0.01, 8, 4, 0.025),
            "Ant": _ars_authors(0.01, 60, 20, 0.015),
        },
    },
}

# Table II as printed: `paper` before the entropy reading was decided (fig2's and fig3's MEPS runs).
PRESETS["paper-literal"] = {
    **PRESETS["paper"],
    "meps": {family: {**values, **LITERAL_ENTROPY} for family, values in TABLE_II.items()},
}

# Where each preset's values come from (`meps-dist presets` prints it).
AUTHORS_REPO = "shilx001/max_entropy_evolution_policy_search@ce108ad"
SOURCES: dict[str, dict[str, dict[str, str]]] = {
    "paper": {
        "meps": {
            family: "MEPS paper, Table II; entropy reading, baseline and shift beyond it (docs/algorithm.md)"
            for family in PAPER_TASKS
        },
        "ves": {family: "MEPS paper, Table III" for family in PAPER_TASKS},
        "cmaes": {family: "MEPS paper, Table IV" for family in PAPER_TASKS},
        "ars": {family: "ARS paper (Mania et al. 2018)" for family in PRESETS["paper"]["ars"]},
    },
    "paper-literal": {
        "meps": {
            family: "MEPS paper, Table II as printed (eq. 19 with the factor n, no baseline, no shift)"
            for family in PAPER_TASKS
        },
        "ves": {family: "MEPS paper, Table III" for family in PAPER_TASKS},
        "cmaes": {family: "MEPS paper, Table IV" for family in PAPER_TASKS},
        "ars": {family: "ARS paper (Mania et al. 2018)" for family in PRESETS["paper"]["ars"]},
    },
    "authors": {
        "meps": {family: f"{AUTHORS_REPO}:{family.lower()}_meARS.py" for family in PAPER_TASKS},
        "ars": {family: f"{AUTHORS_REPO}:{family.lower()}_ars.py" for family in PAPER_TASKS},
    },
}


def task_family(env_id: str) -> str:
    """'HalfCheetah-v5' -> 'HalfCheetah'; a namespaced id keeps its namespace."""
    name, sep, version = env_id.rpartition("-v")
    return name if sep and version.isdigit() else env_id


def preset_values(preset: str, algo: str, env_id: str) -> dict[str, Any]:
    """The preset's values for (algo, task), or a ConfigError saying what exists."""
    if preset not in PRESETS:
        raise ConfigError(
            f"unknown preset {preset!r}; available: {', '.join(sorted(PRESETS))} (see `meps-dist presets`)"
        )
    by_task = PRESETS[preset].get(algo, {})
    family = task_family(env_id)
    if family not in by_task:
        covered = ", ".join(sorted(by_task)) or "no task"
        raise ConfigError(
            f"preset {preset!r} has no {algo} values for {env_id!r} (it covers {covered}); "
            f"drop --preset to use the documented defaults, or set values with --set"
        )
    return dict(by_task[family])


def list_presets() -> list[tuple[str, str, str, dict[str, Any], str]]:
    """(preset, algo, task family, values, source) rows for `meps-dist presets`."""
    return [
        (name, algo, family, values, SOURCES.get(name, {}).get(algo, {}).get(family, ""))
        for name, algos in PRESETS.items()
        for algo, tasks in algos.items()
        for family, values in tasks.items()
    ]
