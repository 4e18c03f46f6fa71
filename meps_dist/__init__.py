"""meps-dist: evolution-strategies reinforcement learning on MuJoCo (MEPS, ARS, vanilla ES, CMA-ES).

The Python API is two calls: `train`, the same path as `meps-dist train`, and `load_policy`, a
trained policy to run in one's own loop:

    import meps_dist
    result = meps_dist.train("meps", "Hopper-v5", preset="paper", timesteps=300_000, seed=1, alpha=0.05)
    result.final_eval["eval_return"], result.logdir
    policy = meps_dist.load_policy(result.logdir)
    action = policy.act(obs)
"""

from __future__ import annotations

from meps_dist._blas import pin_openblas_kernel

pin_openblas_kernel()  # before anything loads numpy: one BLAS kernel on every x86-64 CPU (_blas.py)

import json  # noqa: E402
from typing import Any, Callable  # noqa: E402

__version__ = "0.1.0"


def _override(key: str, value: Any) -> str:
    """KEY=VALUE as --set takes it."""
    if key == "hidden" and isinstance(value, (list, tuple)):  # hidden=(64, 64), as --set hidden=64,64
        return f"{key}={','.join(str(int(n)) for n in value)}"
    text = value if isinstance(value, str) else "none" if value is None else json.dumps(value)
    return f"{key}={text}"


def train(
    algo: str,
    env: str,
    *,
    preset: str | None = None,
    seed: int | None = None,
    iterations: int | None = None,
    timesteps: int | None = None,
    logdir: str | None = None,
    overwrite: bool = False,
    executor: str | None = None,
    workers: int | None = None,
    ray_address: str | None = None,
    env_kwargs: dict | None = None,
    on_metrics: Callable[[dict], None] | None = None,
    verbose: bool = False,
    **overrides: Any,
):
    """Train `algo` (meps, ars, ves, cmaes) on the gymnasium task `env` and return a
    `meps_dist.engine.run.TrainResult` (logdir, finished, final_eval, the metrics rows, ...).

    Keyword arguments beyond the named ones are config values, as `--set` takes them (`lr=0.01`,
    `N=8`, `alpha=0`, `reward_shift=1`, `eval_episodes=5`); `env_kwargs` are the task's own keyword
    arguments. What is left out takes meps_dist.config.RunConfig's default (seed 1, the serial
    executor, 1 worker) and the budget 1M environment steps; `logdir` runs/{env}__{algo}__{seed}__{time}.
    `on_metrics` receives each iteration's row (a Ray Tune trial reports it, say). Bad input raises
    a meps_dist.errors.MepsError whose message says what to change."""
    from meps_dist.engine import run as run_module

    settings = [_override(k, v) for k, v in overrides.items()]
    settings += [_override(f"env.{k}", v) for k, v in (env_kwargs or {}).items()]
    session = run_module.create(
        algo,
        env,
        preset,
        settings,
        logdir=logdir,
        overwrite=overwrite,
        seed=seed,
        iterations=iterations,
        timesteps=timesteps,
        executor=executor,
        workers=workers,
        ray_address=ray_address,
    )
    say = print if verbose else run_module.silent
    return run_module.train(session, on_row=on_metrics, say=say)


def load_policy(path):
    """The trained policy in `path`: a policy .npz, or a run's logdir (its policy_final.npz, else
    policy_last.npz, else its latest checkpoint). It has `act(obs)`: the normalisation, the policy
    (linear or MLP) and the clipping into the task's action bounds, in plain numpy, without Ray;
    and `env_id`, `algo`, `policy` (the family and sizes), `mu`, `obs_mean`, `obs_std`. A file
    from before policies had families loads as the linear policy it is."""
    from meps_dist.engine.evaluation import load_policy as load

    return load(path)


__all__ = ["train", "load_policy", "__version__"]
