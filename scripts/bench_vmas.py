#!/usr/bin/env python3
"""VMAS's env.step on CPU for its flocking or navigation scenario: the peer that
`python -m starling.bench --vmas-python PY` compares Starling's vector API with.

Prints one JSON line with agent_steps_per_s = agents*envs*steps/seconds.
Random actions (within each agent's action range, via env.get_random_actions)
are pre-generated before timing and cycled, so RNG cost is not measured.
"""
import argparse
import json
import time

import torch
import vmas


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--scenario", default="flocking", choices=["flocking", "navigation"])
    p.add_argument("--agents", type=int, default=50)
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--action-sets", type=int, default=16)
    p.add_argument("--spawn-extent", type=float, default=None,
                   help="navigation only: world_spawning_x/y half-width. VMAS's default (1) "
                        "cannot fit 2*n_agents entities (agents+goals, min spacing 0.25) for "
                        "large n, and its spawn loop then never ends; default here is "
                        "max(1, 0.35*sqrt(agents)), i.e. ~20%% disk coverage.")
    a = p.parse_args()

    torch.set_num_threads(a.threads)
    # Both scenarios take the agent count as `n_agents` (vmas/scenarios/*.py).
    extra = {}
    if a.scenario == "navigation":
        ext = a.spawn_extent if a.spawn_extent is not None else max(1.0, 0.35 * a.agents ** 0.5)
        extra = {"world_spawning_x": ext, "world_spawning_y": ext}
    env = vmas.make_env(
        scenario=a.scenario,
        num_envs=a.envs,
        device="cpu",
        continuous_actions=True,
        n_agents=a.agents,
        seed=0,
        **extra,
    )
    env.reset()
    action_sets = [env.get_random_actions() for _ in range(a.action_sets)]

    with torch.no_grad():
        t0 = time.perf_counter()
        for i in range(a.steps):
            env.step(list(action_sets[i % a.action_sets]))
        seconds = time.perf_counter() - t0

    print(json.dumps({
        "simulator": "vmas",
        "scenario": a.scenario,
        "agents": a.agents,
        "envs": a.envs,
        "steps": a.steps,
        "threads": a.threads,
        "seconds": seconds,
        "agent_steps_per_s": a.agents * a.envs * a.steps / seconds,
        **({"spawn_extent": extra["world_spawning_x"]} if extra else {}),
        "vmas_version": vmas.__version__,
        "torch_version": torch.__version__,
    }))


if __name__ == "__main__":
    main()
