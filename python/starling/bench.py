"""Throughput of the vector API: ``python -m starling.bench``.

Steps a :class:`starling.VecEnv` (default: 64 swarms of 50 drones on obstacles-50)
from Python, every drone flying 0.6 × its observed goal direction (computed from the
observations with numpy, as a policy's actions would be), and then the same loop
entirely in Rust (``VecEnv.bench_native``), on the same threads. Prints one JSON line:
agent-steps/s of both and their ratio. With ``--trainer PATH`` it adds the Rust-only
``trainer bench`` (one thread, no vector env); with ``--vmas-python PATH`` it runs
``scripts/bench_vmas.py`` under that interpreter (a venv with VMAS and CPU torch) at
the same agents × envs and threads.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m starling.bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="obstacles-50")
    p.add_argument("--agents", type=int, default=50)
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=200, help="vector steps timed (after --warmup)")
    p.add_argument("--warmup", type=int, default=20)
    p.add_argument("--threads", type=int, default=None, help="rayon threads (default: all cores)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--trainer", help="a trainer binary: add `trainer bench` (one thread)")
    p.add_argument("--vmas-python", help="an interpreter with vmas and torch: add VMAS's flocking and navigation")
    a = p.parse_args(argv)
    if a.threads is not None:
        # Read by rayon when its pool starts (at the first vector step).
        os.environ["RAYON_NUM_THREADS"] = str(a.threads)

    import numpy as np

    import starling
    from starling import _starling

    v = starling.VecEnv(a.scenario, num_envs=a.envs, agents=a.agents, seed=a.seed)
    obs, info = v.reset()
    active = info["active"]

    def run(steps):
        nonlocal obs, active
        agent_steps = 0
        for _ in range(steps):
            actions = 0.6 * obs[:, :, -4:-1].astype(np.float64)
            agent_steps += int(active.sum())
            obs, _, _, _, info = v.step(actions)
            active = info["active"]
        return agent_steps

    run(a.warmup)
    t0 = time.perf_counter()
    py_steps = run(a.steps)
    py_s = time.perf_counter() - t0
    native = starling.VecEnv(a.scenario, num_envs=a.envs, agents=a.agents, seed=a.seed)
    native.native.bench_native(a.warmup)
    rs_steps, rs_s = native.native.bench_native(a.steps)
    out = {
        "scenario": a.scenario,
        "agents": a.agents,
        "envs": a.envs,
        "steps": a.steps,
        "threads": _starling.num_threads(),
        "python_vec_agent_steps_per_s": py_steps / py_s,
        "rust_vec_agent_steps_per_s": rs_steps / rs_s,
    }
    out["python_over_rust"] = out["python_vec_agent_steps_per_s"] / out["rust_vec_agent_steps_per_s"]
    if a.trainer:
        scen = a.scenario if a.scenario.endswith(".toml") else f"configs/scenarios/{a.scenario}.toml"
        r = subprocess.run(
            [a.trainer, "bench", "--scenario", scen, "--agents", str(a.agents), "--steps", str(a.steps * 10), "--json"],
            check=True, capture_output=True, text=True,
        )
        tb = json.loads(r.stdout.strip().splitlines()[-1])
        out["trainer_bench_one_thread_agent_steps_per_s"] = tb["agent_steps_per_s"]
    if a.vmas_python:
        script = Path(__file__).resolve().parents[2] / "scripts" / "bench_vmas.py"
        if not script.is_file():
            script = Path("scripts/bench_vmas.py")
        for scenario in ("flocking", "navigation"):
            r = subprocess.run(
                [a.vmas_python, str(script), "--scenario", scenario, "--agents", str(a.agents), "--envs", str(a.envs),
                 "--steps", str(max(a.steps // 4, 10)), "--threads", str(out["threads"])],
                check=True, capture_output=True, text=True,
            )
            vm = json.loads(r.stdout.strip().splitlines()[-1])
            out[f"vmas_{scenario}_agent_steps_per_s"] = vm["agent_steps_per_s"]
            out[f"python_over_vmas_{scenario}"] = out["python_vec_agent_steps_per_s"] / vm["agent_steps_per_s"]
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
