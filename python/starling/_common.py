"""What the environments share: the seed and override conventions, the spaces."""

from __future__ import annotations

import json
import os

import numpy as np
from gymnasium import spaces


def root_seed(seed: int | None) -> int:
    """The root seed: ``seed``, or 64 bits of OS entropy when None (as Gymnasium
    draws an unseeded environment's seed)."""
    if seed is None:
        return int.from_bytes(os.urandom(8), "little")
    return check_seed(seed, "seed")


def check_seed(seed, what: str) -> int:
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"{what}: an integer in 0..2**64, not {seed!r}")
    seed = int(seed)
    if not 0 <= seed < 2**64:
        raise ValueError(f"{what}: {seed} is outside 0..2**64")
    return seed


def overrides_json(overrides: dict) -> str | None:
    """Scenario overrides (keyword arguments) as JSON for the native side, which merges
    them over the scenario like an overlay file and refuses unknown keys by name."""
    if not overrides:
        return None
    try:
        return json.dumps(overrides, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise ValueError(f"overrides: {e}") from None


def observation_space(native) -> spaces.Box:
    lo, hi = native.observation_bounds()
    return spaces.Box(low=lo, high=hi, dtype=np.float32)


def action_space(native) -> spaces.Box:
    if native.action_frame == "heading":
        return spaces.Box(low=-1.0, high=1.0, shape=(3,), dtype=np.float32)
    v = native.v_max_m_s
    return spaces.Box(low=-v, high=v, shape=(3,), dtype=np.float64)
