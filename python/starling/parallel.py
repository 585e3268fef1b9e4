"""The PettingZoo ``ParallelEnv`` over one Starling swarm."""

from __future__ import annotations

import json

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from . import _starling
from ._common import action_space, check_seed, observation_space, overrides_json, root_seed

#: ``infos[agent]["status"]`` codes: index → name.
STATUS_NAMES = ("flying", "arrived", "collided", "landed")


class StarlingParallelEnv(ParallelEnv):
    """N quadcopters flying to a goal through obstacles inside a virtual corridor.

    - Agents ``drone_0`` … ``drone_{N-1}``; an agent leaves ``agents`` when it arrives
      or collides (terminated) or when the episode's time runs out (truncated).
    - Observation: the drone's flat observation (float32, ``observation_space``'s
      bounds are what the model guarantees, ±inf elsewhere), egocentric in its heading
      frame; layout in Starling's ``flock::obs`` docs (self 12, K neighbours × 8,
      R rays, goal 4). An agent's observation at the step it terminates is zeros.
    - Action: ``action_frame="heading"`` (default): a velocity in units of v_max in the
      drone's heading frame (forward, left, up), each component clipped to [-1, 1];
      ``"enu"``: a world ENU velocity in m/s (the model clips its norm to v_max).
      Non-finite actions hover the drone. Actions of agents that are no longer in
      ``agents`` are ignored. Where the scenario has a corridor guard or a shield
      (the corridor-true files, the suite), every action passes through them before
      the model flies it, as in ``trainer eval`` and Starling's training;
      ``self.native.flown_setpoints()`` gives what was flown.
    - Reward: the sum of the weighted terms (goal, collision, separation, cohesion,
      alignment, corridor). Every agent's infos, at reset and at every step, have the
      same numeric keys (what TorchRL's ``PettingZooWrapper`` needs):
      ``"status"`` (int: 0 flying, 1 arrived, 2 collided, 3 landed;
      :data:`STATUS_NAMES`) and ``"reward_terms"`` (float64 array of the weighted
      terms and their total, in the order of :func:`starling.reward_names`; zeros at
      reset). When the episode ends, the infos of that step also carry ``"episode"``: the episode's
      metrics (success, collision and deconfliction rates, corridor conformance, …,
      as ``trainer eval`` reports them), unless ``metrics_in_infos=False``;
      :attr:`episode_metrics` has them either way.
    - Seeds: ``reset(seed=S)`` starts episode 0 of root seed ``S``; each later
      ``reset()`` the next episode: episode k is ``trainer eval --seed S``'s episode k.
      ``options`` is accepted for the API and unused.
    """

    metadata = {"name": "starling_flocking_v0", "render_modes": ["rgb_array"], "is_parallelizable": True}

    def __init__(
        self,
        scenario: str = "obstacles-20",
        agents: int | None = None,
        seed: int | None = None,
        action_frame: str = "heading",
        render_mode: str | None = None,
        render_size: tuple[int, int] = (640, 480),
        metrics_in_infos: bool = True,
        **overrides,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r}: Starling renders only 'rgb_array' (or None)")
        if agents is not None:
            agents = check_seed(agents, "agents")
        self.native = _starling.Env(scenario, agents, overrides_json(overrides), action_frame, root_seed(seed))
        self.metrics_in_infos = bool(metrics_in_infos)
        self.render_mode = render_mode
        self.render_size = tuple(render_size)
        n = self.native.agents
        self.possible_agents = [f"drone_{i}" for i in range(n)]
        self.agent_index = {a: i for i, a in enumerate(self.possible_agents)}
        self.agents = []
        self.observation_spaces = {a: observation_space(self.native) for a in self.possible_agents}
        self.action_spaces = {a: action_space(self.native) for a in self.possible_agents}
        self.state_space = spaces.Box(-np.inf, np.inf, shape=(6 * n,), dtype=np.float32)
        self._n_terms = len(_starling.reward_names())
        self._started = False

    def observation_space(self, agent):
        return self.observation_spaces[agent]

    def action_space(self, agent):
        return self.action_spaces[agent]

    @property
    def root_seed(self) -> int:
        return self.native.root_seed

    @property
    def episode_metrics(self) -> dict:
        """The metrics of the episode so far (final once it is over), with its index
        and seed."""
        m = json.loads(self.native.metrics_json())
        m["episode"] = self.native.episode
        m["seed"] = self.native.episode_seed
        return m

    @property
    def episode(self) -> int:
        """Index of the episode being flown under the root seed."""
        return self.native.episode

    def reset(self, seed=None, options=None):
        if seed is not None:
            self.native.reset(check_seed(seed, "seed"))
        elif not self._started:
            self.native.reset(self.native.root_seed)
        else:
            self.native.reset()
        self._started = True
        self.agents = self.possible_agents[:]
        obs = self.native.observations()
        return (
            {a: obs[i] for i, a in enumerate(self.possible_agents)},
            {a: {"status": 0, "reward_terms": np.zeros(self._n_terms)} for a in self.possible_agents},
        )

    def step(self, actions):
        if not self._started:
            raise RuntimeError("step() before reset()")
        if not self.agents:
            raise RuntimeError("step(): the episode is over (no agents left); call reset()")
        if not isinstance(actions, dict):
            raise TypeError(f"actions: a dict of agent name to action, not {type(actions).__name__}")
        n = len(self.possible_agents)
        arr = np.zeros((n, 3), dtype=np.float64)
        live = set(self.agents)
        for agent, a in actions.items():
            i = self.agent_index.get(agent)
            if i is None:
                raise KeyError(f"actions: no agent named {agent!r} (agents are drone_0 … drone_{n - 1})")
            if agent not in live:
                continue
            v = np.asarray(a, dtype=np.float64)
            if v.shape != (3,):
                raise ValueError(f"actions[{agent!r}]: shape {v.shape}, expected (3,)")
            arr[i] = v
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise KeyError(f"actions: no action for {', '.join(missing)}")
        self.native.step(arr)
        status = self.native.status()
        obs = self.native.observations()
        rew = self.native.rewards()
        terms = self.native.reward_terms()
        done = self.native.done()
        o, r, te, tr, info = {}, {}, {}, {}, {}
        for agent in self.agents:
            i = self.agent_index[agent]
            o[agent] = obs[i]
            r[agent] = float(rew[i])
            te[agent] = bool(status[i] != 0)
            tr[agent] = bool(status[i] == 0 and done)
            info[agent] = {"status": int(status[i]), "reward_terms": terms[i]}
        if done and self.metrics_in_infos:
            metrics = self.episode_metrics
            for agent in self.agents:
                info[agent]["episode"] = metrics
        self.agents = [a for a in self.agents if not (te[a] or tr[a])]
        return o, r, te, tr, info

    def state(self):
        """Every drone's true position and velocity (world ENU), flattened, float32."""
        return np.concatenate([self.native.positions(), self.native.velocities()], axis=1).astype(np.float32).ravel()

    def events(self) -> list[dict]:
        """The episode's events so far (arrivals, collisions, losses of separation,
        corridor exits and re-entries), as dicts."""
        return json.loads(self.native.events_json())

    def render(self):
        if self.render_mode is None:
            import gymnasium

            gymnasium.logger.warn("render() without a render_mode: pass render_mode='rgb_array'")
            return None
        w, h = self.render_size
        return self.native.render(w, h)

    def close(self):
        pass


def parallel_env(scenario: str = "obstacles-20", agents: int | None = None, seed: int | None = None, **kwargs):
    """A Starling swarm as a PettingZoo ``ParallelEnv``.

    ``scenario``: a built-in scenario's name (:func:`starling.scenario_names`) or a
    scenario file's path. ``agents``: the drone count (the scenario's when None).
    ``seed``: the root seed (64 bits of OS entropy when None). Other keyword
    arguments: ``action_frame``, ``render_mode``, ``render_size``, and scenario keys
    overriding the file's (``max_time_s=30``, ``sensing={"packet_loss": 0.1}``), each
    checked like a scenario file's (unknown keys raise, naming the key).
    """
    return StarlingParallelEnv(scenario=scenario, agents=agents, seed=seed, **kwargs)


def env(**kwargs):
    """The same swarm as a PettingZoo AEC environment (``parallel_to_aec``)."""
    return parallel_to_aec(parallel_env(**kwargs))
