"""Scoring a saved policy, and rendering it to a video: what `meps-dist eval` runs."""

from __future__ import annotations

import dataclasses
import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from meps_dist.core.envs import make_env
from meps_dist.core.messages import RolloutContext
from meps_dist.core.policy import PolicyShape, normalise, policy_action
from meps_dist.core.seeding import eval_seed, evaluation_seed
from meps_dist.engine.run_dir import CONFIG, POLICY_FINAL, POLICY_LAST, RunDir
from meps_dist.errors import LogdirError, RolloutError, TaskError


@dataclass(frozen=True)
class Policy:
    """A trained mean policy, as `meps_dist.load_policy` returns it: `act(obs)` is the action the
    run's evaluation took at `obs` (normalised, run through the policy, clipped into the task's
    action bounds), for a plain gymnasium loop without Ray."""

    mu: np.ndarray
    obs_mean: np.ndarray
    obs_std: np.ndarray
    env_id: str
    algo: str
    source: Path
    run_settings: dict = field(
        default_factory=dict
    )  # seed, max_episode_steps, clip_actions, env_kwargs of the run, if known
    shape: PolicyShape | None = None  # None: the linear policy of mu's shape (a file from before families)
    act_low: np.ndarray | None = None  # the task's action bounds, where the file records them
    act_high: np.ndarray | None = None

    @property
    def policy(self) -> PolicyShape:
        """The policy's family and sizes."""
        return self.shape if self.shape is not None else PolicyShape(*self.mu.shape)

    def act(
        self, obs: np.ndarray, low: np.ndarray | None = None, high: np.ndarray | None = None, clip: bool | None = None
    ) -> np.ndarray:
        """The action at observation `obs` (or a batch of them, (..., obs_dim)), clipped into
        [low, high], by default the task's bounds the policy records; `clip` by default as its run
        did (`clip_actions`, else True)."""
        s = normalise(np.asarray(obs, dtype=np.float64), self.obs_mean, self.obs_std)
        action = policy_action(self.policy, self.mu, s)
        if not (self.run_settings.get("clip_actions", True) if clip is None else clip):
            return action
        low = self.act_low if low is None else low
        high = self.act_high if high is None else high
        return action if low is None or high is None else np.clip(action, low, high)


def load_policy(path: str | Path) -> Policy:
    """A policy .npz, or a run's logdir (its policy_final.npz, else policy_last.npz, else the
    latest checkpoint, so a run still in progress can be looked at)."""
    path = Path(path)
    if path.is_dir():
        settings = _run_settings(path)
        for name in (POLICY_FINAL, POLICY_LAST):
            if (path / name).is_file():
                return dataclasses.replace(load_policy(path / name), run_settings=settings)
        from meps_dist.engine.checkpoint import checkpoint_files, load_latest_checkpoint

        if checkpoint_files(path):
            state, ckpt, _ = load_latest_checkpoint(path)
            saved, task = state["policy"], (state["env_id"], state["algo"])
            try:
                policy = _policy(saved, saved.get("shape"), saved.get("act_bounds"), *task, ckpt)
            except (ValueError, IndexError, KeyError) as exc:
                raise LogdirError(f"the checkpoint {str(ckpt)!r} holds no policy this version reads ({exc})") from None
            return dataclasses.replace(policy, run_settings=settings)
        raise LogdirError(f"{str(path)!r} holds no policy ({POLICY_FINAL}, {POLICY_LAST}) and no checkpoint")
    if not path.is_file():
        raise LogdirError(f"no policy at {str(path)!r}: give a policy .npz or a run's logdir")
    if not zipfile.is_zipfile(path):  # np.load would read it as a pickle, and suggest allowing that
        raise LogdirError(
            f"{str(path)!r} is not a meps-dist policy file: that is an .npz archive written by meps-dist train "
            f"(policy_final.npz or policy_last.npz in a run's logdir); give one of those, or the logdir itself"
        )
    try:
        with np.load(path, allow_pickle=False) as data:
            shape = json.loads(str(data["policy"])) if "policy" in data else None
            bounds = (data["act_low"], data["act_high"]) if "act_low" in data and "act_high" in data else None
            policy = _policy(data, shape, bounds, str(data["env_id"]), str(data["algo"]), path)
    except (OSError, ValueError, KeyError, IndexError) as exc:
        raise LogdirError(f"{str(path)!r} is not a meps-dist policy file ({exc})") from None
    # a policy file in its run's logdir: the run's settings (seed, time limit, task arguments) come along
    return dataclasses.replace(policy, run_settings=_run_settings(path.parent))


def _policy(arrays, shape: dict | None, bounds, env_id: str, algo: str, source: Path) -> Policy:
    """A Policy from a policy file's or a checkpoint's arrays (mu, obs_mean, obs_std), the shape it
    records (none: the linear policy of mu's shape, a file from before policy families) and the
    action bounds it records; ValueError where they do not fit together."""
    mu = np.asarray(arrays["mu"], dtype=np.float64)
    obs_mean = np.asarray(arrays["obs_mean"], dtype=np.float64)
    low, high = (None, None) if bounds is None else (np.asarray(b, dtype=np.float64) for b in bounds)
    if shape is None or shape.get("family", "linear") == "linear":
        act_dim = mu.shape[1] if mu.ndim == 2 else -1
    else:  # an MLP's mu is flat: its action size is recorded (or its bounds' size)
        act_dim = int(shape.get("act_dim", -1 if low is None else low.size))
    if act_dim < 1:
        raise ValueError(f"its mu of shape {mu.shape} and what it records give no action size")
    policy = PolicyShape.from_json(len(obs_mean), act_dim, shape)
    if policy.param_shape != mu.shape:
        raise ValueError(f"its mu has shape {mu.shape}, not the {policy.describe()} it records")
    std = np.asarray(arrays["obs_std"], dtype=np.float64)
    return Policy(mu, obs_mean, std, env_id, algo, source, shape=policy, act_low=low, act_high=high)


def _run_settings(logdir: Path) -> dict:
    from meps_dist.config import env_kwargs_from_json

    if not (logdir / CONFIG).is_file():
        return {}  # a policy file on its own
    try:
        run = RunDir(logdir).read_config()["run"]
    except LogdirError:
        return {}
    settings = {
        k: run[k]
        for k in ("seed", "max_episode_steps", "clip_actions", "env_kwargs", "final_eval_episodes")
        if k in run
    }
    if "env_kwargs" in settings:
        settings["env_kwargs"] = env_kwargs_from_json(settings["env_kwargs"])
    if run.get("eval_seeds") == "per_evaluation":
        # the final mean is the one the iteration after the last starts from: its evaluation's seeds
        final = RunDir(logdir).final_eval()
        rows = RunDir(logdir).metrics() if final is None else []
        settings["eval_iteration"] = final["iteration"] if final else (rows[-1]["iteration"] if rows else 0)
    return settings


def _write_video(frames: list[np.ndarray], path: Path, fps: float) -> None:
    import imageio.v2 as imageio

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.suffix.lower() == ".gif":
            imageio.mimsave(path, frames, duration=1000.0 / fps, loop=0)
            return
        with imageio.get_writer(path, fps=fps, codec="libx264", quality=6, macro_block_size=1) as writer:
            for frame in frames:
                writer.append_data(frame)
    except (OSError, RuntimeError, ValueError) as exc:
        raise LogdirError(f"cannot write the video {str(path)!r}: {exc}") from None


def _check_shape(policy: Policy, env_id: str, obs_dim: int, act_dim: int) -> None:
    shape = policy.policy
    if (shape.obs_dim, shape.act_dim) != (obs_dim, act_dim) or policy.obs_mean.shape != (obs_dim,):
        raise TaskError(
            f"the policy in {str(policy.source)!r} maps {shape.obs_dim} observations to {shape.act_dim} "
            "actions, "
            f"but {env_id!r} observes {obs_dim} and acts with {act_dim}; it was trained on {policy.env_id!r}"
        )


def evaluate_policy(
    policy: Policy,
    episodes: int,
    seed: int = 0,
    env_id: str | None = None,
    max_episode_steps: int | None = None,
    video: Path | None = None,
    width: int = 320,
    height: int = 240,
    clip_actions: bool = True,
    env_kwargs: dict | None = None,
    iteration: int | None = None,
) -> list[tuple[float, int]]:
    """(return, length) of `episodes` episodes from env seeds eval_seed(seed, k) (with
    `iteration`, evaluation_seed(seed, iteration, k): a run with eval_seeds = "per_evaluation"),
    the mean policy without noise, run by the rollout engine (core/rollout.py) as a run's own
    evaluation is; with `video`, the first episode is rendered offscreen to MP4 (or GIF)."""
    from meps_dist.core.noise import NoiseTable
    from meps_dist.core.rollout import JobFailure, run_jobs
    from meps_dist.core.sims import make_sims
    from meps_dist.engine.learner import eval_jobs

    env_id = env_id or policy.env_id
    sims = make_sims(lambda: make_env(env_id, max_episode_steps, env_kwargs))
    try:
        _check_shape(policy, env_id, sims.obs_dim, sims.act_dim)
        context = RolloutContext(
            iteration=0,
            mu=policy.mu,
            sigma=0.0,
            obs_mean=policy.obs_mean,
            obs_std=policy.obs_std,
            clip_actions=clip_actions,
            run_seed=seed,
            policy=None if policy.policy.linear else policy.policy,
        )
        results = run_jobs(
            sims, NoiseTable(0, 1), context, eval_jobs(seed, episodes, iteration=iteration), worker="this process"
        )
    finally:
        sims.close()
    if isinstance(results, JobFailure):
        raise RolloutError(results.message(0))
    out = [(r.env_return, r.steps) for r in results]
    if video is not None:
        first_seed = eval_seed(seed, 0) if iteration is None else evaluation_seed(seed, iteration, 0)
        _record_video(
            policy, env_id, max_episode_steps, env_kwargs, first_seed, clip_actions, Path(video), width, height
        )
    return out


def _record_video(policy, env_id, max_episode_steps, env_kwargs, env_seed, clip_actions, path, width, height) -> None:
    """Render the episode from `env_seed` offscreen, every step, into `path`."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        # NOTE: gymnasium 1.4 renders with a free camera that does not follow HalfCheetah unless a
        # camera is named; the MuJoCo tasks' "track" camera follows the body (absent: free camera)
        env = make_env(
            env_id,
            max_episode_steps,
            env_kwargs,
            render_mode="rgb_array",
            width=width,
            height=height,
            camera_name="track",
        )
    except TaskError:
        env = make_env(env_id, max_episode_steps, env_kwargs, render_mode="rgb_array", width=width, height=height)

    def render():
        try:
            return env.render()
        except Exception as exc:  # noqa: BLE001 - a missing GL library surfaces here
            raise TaskError(
                f"offscreen rendering failed with MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}: {type(exc).__name__}: "
                f"{exc}. "
                f"Install EGL (Debian: libegl1) or set MUJOCO_GL=osmesa"
            ) from None

    try:
        low, high = env.action_space.low, env.action_space.high
        obs, _ = env.reset(seed=env_seed)
        frames, done = [render()], False
        while not done:
            obs, _, terminated, truncated, _ = env.step(policy.act(obs, low, high, clip_actions))
            done = terminated or truncated
            frames.append(render())
        _write_video(frames, path, env.metadata.get("render_fps") or 30)
    finally:
        env.close()
