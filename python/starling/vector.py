"""The batched vector environment: many swarms, one call, numpy arrays."""

from __future__ import annotations

import json

import numpy as np

from . import _starling
from ._common import action_space, check_seed, observation_space, overrides_json, root_seed


class VecEnv:
    """``num_envs`` swarms of one scenario stepped together.

    Arrays are (num_envs, agents, …): ``step(actions)`` takes actions of shape
    (num_envs, agents, 3) and returns ``obs`` (float32, num_envs × agents × obs_dim),
    ``rewards`` (float64), ``terminated`` and ``truncated`` (bool; true at the step a
    drone arrives or collides, resp. at the step the time runs out for a drone still
    flying) and ``info``: ``info["active"]`` (bool: the drone acts at the next step —
    it flies and its episode goes on; what to mask the next step's transitions with),
    ``info["reset"]`` (bool per env: it started a new episode at this step) and, when
    episodes ended, ``info["episodes"]``: one dict per ended episode (env, episode
    index, seed, metrics).

    Autoreset is next-step (Gymnasium's default): an env whose episode ended at a
    step starts its next episode at the following step, ignoring that step's actions
    and returning the new episode's first observations with zero rewards. Episodes
    are numbered in the order they start (env order within a step); episode k flies
    ``trainer eval --seed S``'s episode k. Inactive drones' observations are zeros
    and their actions are ignored. Rust steps every swarm in parallel (rayon,
    ``RAYON_NUM_THREADS`` threads) with the GIL released.
    """

    def __init__(
        self,
        scenario: str = "obstacles-20",
        num_envs: int = 64,
        agents: int | None = None,
        seed: int | None = None,
        action_frame: str = "heading",
        **overrides,
    ):
        if agents is not None:
            agents = check_seed(agents, "agents")
        num_envs = check_seed(num_envs, "num_envs")
        self.native = _starling.VecEnv(scenario, num_envs, agents, overrides_json(overrides), action_frame, root_seed(seed))
        t = self.native.template
        self.num_envs = num_envs
        self.num_agents = t.agents
        self.obs_dim = t.obs_dim
        self.single_observation_space = observation_space(t)
        self.single_action_space = action_space(t)
        self._started = False

    @property
    def root_seed(self) -> int:
        return self.native.root_seed

    def reset(self, seed=None):
        """Starts episodes 0 … num_envs−1 of root seed ``seed`` (the constructor's if
        None). Returns ``(obs, info)``."""
        out = self.native.reset(None if seed is None else check_seed(seed, "seed"))
        self._started = True
        obs, _, _, _, active, reset, _ = out
        return obs, {"active": active, "reset": reset}

    def step(self, actions):
        if not self._started:
            raise RuntimeError("step() before reset()")
        a = np.asarray(actions, dtype=np.float64)
        obs, rewards, terminated, truncated, active, reset, finished = self.native.step(a)
        info = {"active": active, "reset": reset}
        if finished:
            info["episodes"] = [
                {"env": e, "episode": k, "seed": s, "metrics": json.loads(m)} for e, k, s, m in finished
            ]
        return obs, rewards, terminated, truncated, info

    def close(self):
        pass
