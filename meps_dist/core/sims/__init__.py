"""Many simulations of one task, stepped together: the rollout engine's view of a task.

A `Sims` holds `capacity` slots. Each slot is one episode in progress; `reset` starts episodes
on some slots, `step` advances some slots by one task step. Both write the slots' rows of the
preallocated `obs`, `reward`, `terminated` and `truncated` arrays, which the engine reads. Where
`time_limit` is set, the engine ends an episode at that many steps itself (gymnasium's TimeLimit);
otherwise `truncated` carries the environment's own truncation.

Two kinds, one meaning:

- `GymSims` (gym_sims.py): one `gymnasium.make(task)` environment per slot, stepped one after
  another. Any task works this way; it is the reference.
- `MujocoSims` (mujoco_sims.py): gymnasium's MuJoCo v5 locomotion tasks re-expressed over raw
  MuJoCo, every slot's observation, reward and termination computed in one numpy expression per
  step, with no wrapper stack and no per-step dicts. The planar tasks (HalfCheetah, Hopper,
  Swimmer, Walker2d) and InvertedPendulum step all slots in one `mujoco.batch.Batch.step` call
  (mujoco >= 4); Ant, Humanoid and HumanoidStandup read contact forces (and Humanoid's body-level
  cinert, cvel, qfrc_actuator), which only `mj_rnePostConstraint` on an `MjData` computes, and
  InvertedDoublePendulum, Reacher and Pusher read site and body positions, so these keep one `MjData`
  per slot and call the same two MuJoCo functions gymnasium calls (as the planar tasks do on an
  older mujoco). Observations, rewards, terminations and truncations are
  bit-identical to gymnasium's for the same seeds and actions (tests/test_sims.py checks every
  step).

The package's files: base.py (`Sims`, `SimStepError`, the slot counts), gym_sims.py, mujoco_sims.py
(with formulas.py: the rewards, observations and resets of the tasks with formulas of their own),
tasks.py (the per-task table, `TASKS`: each task's observation layout, reward terms, health check,
reset noise and the keyword arguments it honours, with the settings read through gymnasium's
public API) and choice.py (`fast_path_for`, which says which tasks have the fast path and why a
task does not, and `make_sims`).
"""

from meps_dist.core.sims.base import GYM_MAX_SLOTS, MAX_SLOTS, SimStepError, Sims
from meps_dist.core.sims.choice import BACKENDS, FAST_PATH_KWARGS, fast_path_for, make_sims
from meps_dist.core.sims.gym_sims import GymSims
from meps_dist.core.sims.mujoco_sims import MujocoSims, mujoco_batch
from meps_dist.core.sims.tasks import TASKS, Task

__all__ = [
    "BACKENDS",
    "FAST_PATH_KWARGS",
    "GYM_MAX_SLOTS",
    "MAX_SLOTS",
    "TASKS",
    "GymSims",
    "MujocoSims",
    "SimStepError",
    "Sims",
    "Task",
    "fast_path_for",
    "make_sims",
    "mujoco_batch",
]
