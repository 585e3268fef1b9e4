"""The `starling` Python package against independent truth: PettingZoo's own API and
seed tests, `trainer eval`'s files, Gymnasium's spaces, and the documented behaviour
on bad input.

Usage: starling_env.py TRAINER OUT_DIR   (run by tests/tests/python_env.rs)
"""

import csv
import json
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import starling
from pettingzoo.test import parallel_api_test, parallel_seed_test

TRAINER, OUT = sys.argv[1], Path(sys.argv[2])
CHECKS = []


def check(f):
    CHECKS.append(f)
    return f


def fly(env, act, seed=None):
    """Flies one episode of a ParallelEnv; returns the final step's infos."""
    obs, _ = env.reset(seed=seed)
    info = {}
    while env.agents:
        obs, _, _, _, info = env.step(act(env, obs))
    return info


@check
def pettingzoo_parallel_api():
    # The peer's own suite: 1000 cycles, random actions from the action spaces.
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # its warnings (agent given data after death, ...) fail too
        parallel_api_test(starling.parallel_env("obstacles-5", seed=11), num_cycles=1000)
        parallel_api_test(starling.parallel_env("open-5", seed=3, action_frame="enu"), num_cycles=1000)


@check
def pettingzoo_parallel_seed():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_seed_test(lambda: starling.parallel_env("obstacles-5"), num_cycles=300)
    # ... and a seed test that can see a difference: different root seeds differ.
    a = starling.parallel_env("obstacles-5", seed=1)
    b = starling.parallel_env("obstacles-5", seed=2)
    oa, _ = a.reset()
    ob, _ = b.reset()
    assert any(not np.array_equal(oa[k], ob[k]) for k in oa), "root seeds 1 and 2 gave the same start"


@check
def infos_are_numeric_with_the_same_keys():
    # TorchRL's PettingZooWrapper builds its spec from reset()'s infos and tensorises them.
    names = starling.reward_names()
    env = starling.parallel_env("obstacles-5", seed=3)
    obs, infos = env.reset()
    keys = {a: set(i) for a, i in infos.items()}
    assert all(k == {"status", "reward_terms"} for k in keys.values()), keys
    assert all(i["status"] == 0 and np.array_equal(i["reward_terms"], np.zeros(len(names))) for i in infos.values())
    last = None
    while env.agents:
        obs, rew, te, tr, infos = env.step(goal_cruise(env, obs))
        for a, i in infos.items():
            assert isinstance(i["status"], int) and 0 <= i["status"] < len(starling.STATUS_NAMES)
            assert i["reward_terms"].shape == (len(names),) and i["reward_terms"].dtype == np.float64
            # the reward is the sum of its weighted terms (all but the `total` column)
            terms = dict(zip(names, i["reward_terms"]))
            assert abs(sum(v for k, v in terms.items() if k != "total") - rew[a]) < 1e-9, (a, terms, rew[a])
            assert terms["total"] == rew[a]
            assert (i["status"] != 0) == te[a], (a, i["status"], te[a])
            if not (env.agents or set(i) == {"status", "reward_terms", "episode"}):
                raise AssertionError(f"the last step's infos lack the episode: {set(i)}")
        last = infos
    m = next(iter(last.values()))["episode"]
    assert m == env.episode_metrics and m["agents"] == 5
    quiet = starling.parallel_env("obstacles-5", seed=3, metrics_in_infos=False)
    obs, _ = quiet.reset()
    while quiet.agents:
        obs, _, _, _, infos = quiet.step(goal_cruise(quiet, obs))
        assert all(set(i) == {"status", "reward_terms"} for i in infos.values())
    assert quiet.episode_metrics == m


def eval_files(scenario, controller, seed, episodes):
    out = OUT / f"eval-{Path(scenario).stem}-{controller}-{seed}"
    subprocess.run(
        [TRAINER, "eval", "--scenario", scenario, "--controller", controller, "--episodes", str(episodes),
         "--seed", str(seed), "--out", str(out)],
        check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    with open(out / "episodes.csv") as f:
        eps = list(csv.DictReader(f))
    with open(out / "final_positions.csv") as f:
        fp = list(csv.DictReader(f))
    return eps, fp


@check
def episodes_equal_trainer_eval():
    cases = [
        ("configs/scenarios/obstacles-5.toml", "obstacles-5", "vasarhelyi", 7001, 2),
        ("configs/scenarios/corridor-true-5.toml", "corridor-true-5", "olfati-saber", 42, 1),
        ("configs/scenarios/ood-noisy-5.toml", "ood-noisy-5", "reynolds", 5, 1),
    ]
    for path, name, controller, seed, episodes in cases:
        eps, fp = eval_files(path, controller, seed, episodes)
        env = starling.parallel_env(name, action_frame="enu")
        b = starling.baseline(controller)
        for k in range(episodes):
            info = fly(env, lambda e, _o: b.act(e), seed=seed if k == 0 else None)
            m = next(iter(info.values()))["episode"]
            row = eps[k]
            assert int(row["seed"]) == m["seed"] == env.native.episode_seed, (name, k, row["seed"], m["seed"])
            for key, v in row.items():
                if key in ("episode", "seed"):
                    continue
                want = None if v == "" else float(v)
                got = m[key]
                assert got == want, f"{name} episode {k}: {key} = {got!r} from Python, {want!r} from trainer eval"
            pos = env.native.positions()
            rows = [r for r in fp if int(r["episode"]) == k]
            assert len(rows) == env.native.agents
            for r in rows:
                want = [float(r["x_m"]), float(r["y_m"]), float(r["z_m"])]
                got = pos[int(r["agent"])].tolist()
                assert got == want, f"{name} episode {k} drone {r['agent']}: {got} vs {want}"


@check
def every_action_passes_the_scenarios_safety_filter():
    # open-5's corridor (half-width 8 m) with the corridor guard turned on stops a drone
    # asked to fly at v_max (3 m/s) into its left wall (+y) 1 m inside it; without the
    # guard it flies out. The filter acts on every action, not only the baselines'.
    def push(ticks=250, **kw):
        env = starling.parallel_env("open-5", seed=5, action_frame="enu", **kw)
        env.reset()
        y_max, cut, rewards, prices = -1e9, 0, [], []
        w_c, k = 1.0, kw.get("reward", {}).get("shield_intervention_penalty", 0.0)
        for _ in range(ticks):
            flying = list(env.agents)
            if not flying:
                break
            _, rew, _, _, infos = env.step({a: np.array([0.0, 3.0, 0.0]) for a in flying})
            flown = env.native.flown_setpoints()
            for a in flying:
                i = int(a.split("_")[1])
                change = np.linalg.norm(flown[i] - np.array([0.0, 3.0, 0.0]))
                cut += change > 1e-9
                prices.append((rew[a], infos[a]["reward_terms"], -w_c * k * change / 3.0))
            y_max = max(y_max, float(env.native.positions()[:, 1].max()))
            rewards.append(sum(rew.values()))
        return y_max, cut, rewards, env.native.positions(), prices

    y_free, cut_free, r_free, pos_free, _ = push()
    assert y_free > 8.0 and cut_free == 0, (y_free, cut_free)
    guard = {"corridor": {"guard_margin_m": 1.0}}
    y_g, cut_g, r_g, pos_g, _ = push(**guard)
    assert y_g < 7.3 and cut_g > 0, (y_g, cut_g)
    # reward.shield_intervention_penalty prices each cut in r_c and the reward, and
    # changes nothing the drones do.
    y_p, cut_p, r_p, pos_p, prices = push(**guard, reward={"shield_intervention_penalty": 1.0})
    assert np.array_equal(pos_p, pos_g) and cut_p == cut_g
    assert sum(r_p) < sum(r_g) - 1.0, (sum(r_p), sum(r_g))
    names = starling.reward_names()
    n = 0
    for (rew, terms, price), base in zip(prices, [t for t in push(**guard)[4]]):
        assert abs(rew - (base[0] + price)) < 1e-9, (rew, base[0], price)
        t = dict(zip(names, terms))
        assert abs(t["collision"] - (dict(zip(names, base[1]))["collision"] + price)) < 1e-9
        n += price < 0
    assert n > 0


def goal_cruise(env, obs):
    """A policy from observations alone: 0.6 × the goal direction (heading frame)."""
    return {a: 0.6 * obs[a][-4:-1] for a in env.agents}


@check
def observations_lie_in_their_space():
    n_checked = 0
    for name, act in [("obstacles-5", goal_cruise), ("ood-noisy-5", goal_cruise), ("obstacles-20", None)]:
        env = starling.parallel_env(name, seed=9)
        rng = np.random.default_rng(0)
        obs, _ = env.reset()
        steps = 0
        while env.agents and steps < 600:
            for a, o in obs.items():
                space = env.observation_space(a)
                assert o.dtype == np.float32 and o.shape == space.shape
                assert space.contains(o), f"{name} {a} tick {env.native.tick}: {o} outside {space}"
                n_checked += 1
            if act is None:
                actions = {a: rng.uniform(-1, 1, 3).astype(np.float32) for a in env.agents}
            else:
                actions = act(env, obs)
            obs, _, _, _, _ = env.step(actions)
            steps += 1
    assert n_checked > 5000, n_checked


def trajectory(name, frame, action, ticks=40, seed=4):
    env = starling.parallel_env(name, seed=seed, action_frame=frame)
    env.reset()
    for _ in range(ticks):
        env.step({a: action for a in env.agents})
    return env.native.positions()


@check
def bad_actions_are_clipped_or_hover():
    for frame in ("heading", "enu"):
        hover = trajectory("open-5", frame, np.zeros(3))
        for bad in ([np.nan, 0, 0], [np.inf, 0, 0], [0, -np.inf, np.nan]):
            got = trajectory("open-5", frame, np.array(bad))
            assert np.array_equal(got, hover), f"{frame}: {bad} did not hover"
    # heading frame: each component clipped to [-1, 1]
    assert np.array_equal(trajectory("open-5", "heading", np.array([5.0, -7.0, 0.5])),
                          trajectory("open-5", "heading", np.array([1.0, -1.0, 0.5])))
    # enu frame: the norm is clipped to v_max (the drones can't outrun it)
    env = starling.parallel_env("open-5", seed=4, action_frame="enu")
    env.reset()
    for _ in range(200):
        env.step({a: np.array([1e9, 0.0, 0.0]) for a in env.agents})
    speed = np.linalg.norm(env.native.velocities(), axis=1)
    assert speed.max() < 1.2 * env.native.v_max_m_s and speed.min() > 0.5 * env.native.v_max_m_s, speed


def raises(exc, needle, f):
    try:
        f()
    except exc as e:
        assert needle in str(e), f"{exc.__name__} without {needle!r}: {e}"
        return
    raise AssertionError(f"no {exc.__name__} ({needle})")


@check
def bad_input_raises_naming_it():
    raises(ValueError, "unknown scenario `no-such`", lambda: starling.parallel_env("no-such"))
    raises(ValueError, "no_such_key", lambda: starling.parallel_env("obstacles-5", no_such_key=1))
    raises(ValueError, "packet_los", lambda: starling.parallel_env("obstacles-5", sensing={"packet_los": 0.1}))
    raises(ValueError, "max_time_s", lambda: starling.parallel_env("obstacles-5", max_time_s=-1.0))
    raises(ValueError, "agents=0", lambda: starling.parallel_env("obstacles-5", agents=0))
    raises(ValueError, "action_frame", lambda: starling.parallel_env("obstacles-5", action_frame="ned"))
    raises(ValueError, "render_mode", lambda: starling.parallel_env("obstacles-5", render_mode="human"))
    raises(ValueError, "unknown baseline", lambda: starling.baseline("boids"))
    raises(ValueError, "cannot read", lambda: starling.parallel_env("/no/such/file.toml"))
    raises(TypeError, "seed", lambda: starling.parallel_env("obstacles-5", seed="7"))
    env = starling.parallel_env("obstacles-5", seed=1)
    raises(RuntimeError, "reset", lambda: env.step({}))
    env.reset()
    good = {a: np.zeros(3) for a in env.agents}
    raises(ValueError, "drone_2", lambda: env.step({**good, "drone_2": np.zeros(2)}))
    raises(KeyError, "drone_99", lambda: env.step({**good, "drone_99": np.zeros(3)}))
    raises(KeyError, "drone_4", lambda: env.step({a: v for a, v in good.items() if a != "drone_4"}))
    v = starling.VecEnv("obstacles-5", num_envs=2, seed=1)
    v.reset()
    raises(ValueError, "expected [2, 5, 3]", lambda: v.step(np.zeros((2, 4, 3))))
    # an override that is right is applied
    e = starling.parallel_env("obstacles-5", agents=3, max_time_s=2.0, sensing={"packet_loss": 0.25})
    assert e.native.agents == 3 and e.native.max_ticks == 100
    assert "packet_loss = 0.25" in e.native.scenario_toml


@check
def vector_env_equals_parallel_env_with_autoreset():
    E, seed = 3, 77
    over = {"max_time_s": 3.0}  # 150 ticks: every episode ends by timeout at the same step
    v = starling.VecEnv("obstacles-5", num_envs=E, seed=seed, **over)
    obs, info = v.reset()
    assert obs.shape == (E, 5, v.obs_dim) and obs.dtype == np.float32
    assert info["reset"].all() and info["active"].all()
    refs = [starling.parallel_env("obstacles-5", seed=seed, **over) for _ in range(E)]
    # env e flies episode e first, then episode E + e (next-step autoreset, env order)
    plan = {e: [E + e] for e in range(E)}
    for e, ref in enumerate(refs):
        ref.reset(seed=seed)
        for _ in range(e):
            ref.reset()
        assert ref.episode == e
    ended = []
    # 150 steps, a reset step, 150 steps: both episodes of every env end, no third starts
    for t in range(2 * 150 + 1):
        actions = 0.6 * obs[:, :, -4:-1].astype(np.float64)
        obs, rew, term, trunc, info = v.step(actions)
        ended += info.get("episodes", [])
        for e, ref in enumerate(refs):
            if info["reset"][e]:
                assert rew[e].sum() == 0 and not term[e].any() and not trunc[e].any()
                nxt = plan[e].pop(0)
                ro, _ = ref.reset()
                while ref.episode < nxt:
                    ro, _ = ref.reset()
                r_obs = np.stack([ro[a] for a in ref.possible_agents])
            else:
                if not ref.agents:
                    raise AssertionError(f"t={t}: env {e} stepped past its episode's end")
                ro, rr, rte, rtr, _ = ref.step({a: actions[e, ref.agent_index[a]] for a in ref.agents})
                r_obs = np.stack([ro.get(a, np.zeros(v.obs_dim, np.float32)) for a in ref.possible_agents])
                for a, i in ref.agent_index.items():
                    assert info["active"][e, i] == (a in ref.agents), (t, e, a)
                    assert rew[e, i] == rr.get(a, 0.0), (t, e, a)
                    assert term[e, i] == rte.get(a, False) and trunc[e, i] == rtr.get(a, False), (t, e, a)
            assert np.array_equal(obs[e], r_obs), f"t={t}: env {e} observations differ"
    got = sorted((d["env"], d["episode"]) for d in ended)
    assert got == [(0, 0), (0, 3), (1, 1), (1, 4), (2, 2), (2, 5)], got
    assert all(d["metrics"]["ticks"] == 150 for d in ended)


@check
def vector_env_releases_the_gil():
    v = starling.VecEnv("obstacles-20", num_envs=8, seed=1)
    # One call long enough to see the other thread run (>= 0.25 s): 150 ticks take
    # 0.04 s on an idle 2-core machine, so size the measured call from a first one.
    _, calib = v.native.bench_native(150)
    ticks = min(20_000, max(150, int(150 * 0.25 / max(calib, 1e-3)) + 1))
    count = [0]
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            count[0] += 1

    th = threading.Thread(target=spin)
    th.start()
    time.sleep(0.05)
    before = count[0]
    agent_steps, seconds = v.native.bench_native(ticks)
    during = count[0] - before
    stop.set()
    th.join()
    assert agent_steps > 0 and seconds > 0.05, (agent_steps, seconds, ticks)
    # With the GIL held for the whole call the other thread could not count at all.
    assert during > 10_000, f"the Python thread counted {during} while Rust stepped for {seconds:.2f} s"


@check
def render_draws_the_top_view():
    env = starling.parallel_env("obstacles-20", seed=2, render_mode="rgb_array", render_size=(320, 240))
    env.reset()
    img = env.render()
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    colours = {tuple(c) for c in img.reshape(-1, 3)[:: 7].tolist()}
    assert (110, 110, 110) in colours, "no obstacle drawn"
    assert (31, 119, 180) in set(map(tuple, img.reshape(-1, 3).tolist())), "no flying drone drawn"
    assert starling.parallel_env("obstacles-5", seed=2).render() is None


if __name__ == "__main__":
    OUT.mkdir(parents=True, exist_ok=True)
    failed = 0
    for f in CHECKS:
        t = time.time()
        try:
            f()
            print(f"ok   {f.__name__} ({time.time() - t:.1f} s)", flush=True)
        except Exception as e:  # report every check, then fail
            failed += 1
            import traceback

            traceback.print_exc()
            print(f"FAIL {f.__name__}: {e}", flush=True)
    print(json.dumps({"checks": len(CHECKS), "failed": failed}))
    sys.exit(1 if failed else 0)
