"""Rule-based flocking controllers acting on an environment from Python."""

from __future__ import annotations

from . import _starling


class Baseline:
    """A rule-based controller (``reynolds``, ``olfati-saber``, ``vasarhelyi``) with the
    scenario's corridor guard and shield, as ``trainer eval --controller NAME`` flies it.
    It keeps per-episode state and starts afresh with each episode."""

    def __init__(self, name: str):
        self._native = _starling.Baseline(name)

    @property
    def name(self) -> str:
        return self._native.name

    def act_array(self, env):
        """Every drone's action now (agents × 3, float64, in ``env``'s action frame)."""
        return self._native.act(_native_env(env))

    def act(self, env) -> dict:
        """The actions of the drones still flying in ``env`` (a
        :class:`~starling.StarlingParallelEnv`), keyed by agent name: what
        ``env.step`` takes. In the ``"enu"`` action frame they are exactly the
        setpoints ``trainer eval`` flies; in ``"heading"`` they are rotated into each
        drone's heading frame and divided by v_max."""
        a = self.act_array(env)
        index = env.agent_index
        return {agent: a[index[agent]] for agent in env.agents}


def baseline(name: str) -> Baseline:
    """The rule-based baseline ``name`` (see :func:`starling.baseline_names`)."""
    return Baseline(name)


def _native_env(env):
    native = getattr(env, "native", env)
    if not isinstance(native, _starling.Env):
        raise TypeError(f"a Starling environment, not {type(env).__name__}")
    return native
