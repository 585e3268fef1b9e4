"""Starling's quadcopter-swarm flocking model from Python.

The simulation is Starling's Rust model (``flock::env::Env``: rigid-body quadcopters
with rotors and a cascaded controller, obstacles, a virtual corridor, local sensing),
the same code ``trainer eval`` flies: with the same scenario, root seed and actions an
episode stepped from here is ``trainer eval``'s episode, bit for bit.

- :func:`parallel_env` — a PettingZoo ``ParallelEnv`` (agents ``drone_0`` …).
- :class:`VecEnv` — many swarms stepped in one call, numpy arrays in and out, the GIL
  released while Rust steps every swarm in parallel.
- :func:`baseline` — a rule-based flocking controller (Reynolds, Olfati-Saber,
  Vásárhelyi) acting on an environment from Python.
"""

from __future__ import annotations

from . import _starling
from ._starling import OBS_LAYOUT_VERSION
from .baseline import Baseline, baseline
from .parallel import STATUS_NAMES, StarlingParallelEnv, parallel_env, env
from .vector import VecEnv


def scenario_names() -> list[str]:
    """The scenarios built into the package (any scenario file's path works too)."""
    return list(_starling.scenario_names())


def baseline_names() -> list[str]:
    """The rule-based baselines :func:`baseline` knows."""
    return list(_starling.baseline_names())


def reward_names() -> list[str]:
    """The weighted reward terms reported in ``infos[agent]["reward_terms"]``."""
    return list(_starling.reward_names())


__all__ = [
    "OBS_LAYOUT_VERSION",
    "STATUS_NAMES",
    "Baseline",
    "StarlingParallelEnv",
    "VecEnv",
    "baseline",
    "baseline_names",
    "env",
    "parallel_env",
    "reward_names",
    "scenario_names",
]
