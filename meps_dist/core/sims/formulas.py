"""Tasks whose reward, observation or reset have their own formulas: InvertedPendulum,
InvertedDoublePendulum, Reacher and Pusher (v5), as `MujocoSims` methods that its `__init__` binds.

Each reproduces the gymnasium method it names, in the same operations and order; the slots'
arrays are MujocoSims's (qpos, qvel, the gathered MjData `fields`, obs, reward, terminated).
"""

from __future__ import annotations

import numpy as np


class OwnFormulas:
    """Mixed into MujocoSims: the formulas of the tasks that are not forward-reward locomotion."""

    def _draw_reacher(self, rng) -> tuple[np.ndarray, np.ndarray]:
        """ReacherEnv.reset_model: arm noise, a goal drawn until inside the 0.2 circle, small qvel noise."""
        qpos = rng.uniform(low=-0.1, high=0.1, size=self.nq) + self.init_qpos
        while True:
            goal = rng.uniform(low=-0.2, high=0.2, size=2)
            if np.linalg.norm(goal) < 0.2:
                break
        qpos[-2:] = goal
        qvel = self.init_qvel + rng.uniform(low=-0.005, high=0.005, size=self.nv)
        qvel[-2:] = 0
        return qpos, qvel

    def _reward_alive(self, rows, x_velocity, a):
        """InvertedPendulumEnv.step: reward int(not terminated), terminated where unhealthy."""
        healthy = self._healthy(rows)
        self.reward[rows] = healthy
        self.terminated[rows] = ~healthy

    def _reward_double_pendulum(self, rows, x_velocity, a):
        """InvertedDoublePendulumEnv.step and _get_rew, from the tip site's x and z (its "x, _, y")."""
        # NOTE: gymnasium squares numpy scalars with **, which is libm's pow; so does np.float_power,
        # while an array's ** 2 is np.square, which differs from pow in the last bit now and then
        site = self.fields["site_xpos"][rows, 0]
        x, y = site[:, 0], site[:, 2]
        qvel = self.qvel[rows]
        v1, v2 = qvel[:, 1], qvel[:, 2]
        terminated = y <= 1
        dist_penalty = 0.01 * np.float_power(x, 2.0) + np.float_power(y - 2, 2.0)
        vel_penalty = 1e-3 * np.float_power(v1, 2.0) + 5e-3 * np.float_power(v2, 2.0)
        alive_bonus = self.healthy_reward * ~terminated
        self.reward[rows] = alive_bonus - dist_penalty - vel_penalty
        self.terminated[rows] = terminated

    def _observe_double_pendulum(self, rows) -> None:
        """InvertedDoublePendulumEnv._get_obs: qpos[:1], sin and cos of qpos[1:], clipped qvel and
        clipped qfrc_constraint[:1]."""
        obs, qpos, nq, nv = self.obs, self.qpos[rows], self.nq, self.nv
        obs[rows, :1] = qpos[:, :1]
        obs[rows, 1:nq] = np.sin(qpos[:, 1:])
        obs[rows, nq : 2 * nq - 1] = np.cos(qpos[:, 1:])
        obs[rows, 2 * nq - 1 : 2 * nq - 1 + nv] = np.clip(self.qvel[rows], -10, 10)
        obs[rows, 2 * nq - 1 + nv :] = np.clip(self.fields["qfrc_constraint"][rows, :1], -10, 10)

    def _fingertip_to_target(self, rows) -> np.ndarray:
        xpos = self.fields["xpos"][rows]
        return xpos[:, self._fingertip] - xpos[:, self._target]  # get_body_com("fingertip") - ("target")

    def _reward_reacher(self, rows, x_velocity, a):
        """ReacherEnv._get_rew: -|fingertip - target| * dist weight - sum(action^2) * control weight."""
        # np.linalg.norm row by row: the norm of one vector, as gymnasium takes it
        distance = np.array([np.linalg.norm(vec) for vec in self._fingertip_to_target(rows)])
        reward_dist = -distance * self.wd
        reward_ctrl = -np.add.reduce(np.square(a), axis=1) * self.wc
        self.reward[rows] = reward_dist + reward_ctrl

    def _observe_reacher(self, rows) -> None:
        """ReacherEnv._get_obs: cos and sin of qpos[:2], qpos[2:], qvel[:2], (fingertip - target)[:2]."""
        obs, qpos, nq = self.obs, self.qpos[rows], self.nq
        obs[rows, 0:2] = np.cos(qpos[:, :2])
        obs[rows, 2:4] = np.sin(qpos[:, :2])
        obs[rows, 4 : nq + 2] = qpos[:, 2:]
        obs[rows, nq + 2 : nq + 4] = self.qvel[rows, :2]
        obs[rows, nq + 4 :] = self._fingertip_to_target(rows)[:, :2]

    def _draw_pusher(self, rng) -> tuple[np.ndarray, np.ndarray]:
        """PusherEnv.reset_model: the cylinder drawn until farther than 0.17 from the goal at (0, 0),
        small arm qvel noise, the cylinder and the goal at rest."""
        # NOTE: gymnasium writes into init_qpos itself (`qpos = self.init_qpos`), only its last four
        # entries, which every reset overwrites: a copy gives the same state
        qpos = self.init_qpos.copy()
        goal = np.asarray([0, 0])
        while True:
            cylinder = np.concatenate([rng.uniform(low=-0.3, high=0, size=1), rng.uniform(low=-0.2, high=0.2, size=1)])
            if np.linalg.norm(cylinder - goal) > 0.17:
                break
        qpos[-4:-2] = cylinder
        qpos[-2:] = goal
        qvel = self.init_qvel + rng.uniform(low=-0.005, high=0.005, size=self.nv)
        qvel[-4:] = 0
        return qpos, qvel

    def _reward_pusher(self, rows, x_velocity, a):
        """PusherEnv._get_rew: -|object - tips_arm| * near weight - |object - goal| * dist weight
        - sum(action^2) * control weight, summed as dist + ctrl + near."""
        xpos = self.fields["xpos"][rows]
        obj = xpos[:, self._object]
        near = -np.array([np.linalg.norm(vec) for vec in obj - xpos[:, self._tips_arm]]) * self.wn
        dist = -np.array([np.linalg.norm(vec) for vec in obj - xpos[:, self._goal]]) * self.wd
        ctrl = -np.add.reduce(np.square(a), axis=1) * self.wc
        self.reward[rows] = dist + ctrl + near

    def _observe_pusher(self, rows) -> None:
        """PusherEnv._get_obs: qpos[:7], qvel[:7], the positions of tips_arm, object and goal."""
        obs, xpos = self.obs, self.fields["xpos"][rows]
        obs[rows, 0:7] = self.qpos[rows, :7]
        obs[rows, 7:14] = self.qvel[rows, :7]
        obs[rows, 14:17] = xpos[:, self._tips_arm]
        obs[rows, 17:20] = xpos[:, self._object]
        obs[rows, 20:23] = xpos[:, self._goal]
