"""Minimal PPO-clip on starling.VecEnv in plain torch: one MLP actor and one critic shared by all
drones, masked by info["active"]. Checked with torch 2.15 on the CPU: `python python/examples/vec_ppo.py`."""
import numpy as np
import torch
import torch.nn as nn

import starling

torch.manual_seed(0)
torch.set_num_threads(1)
E, T, ITERS, EPOCHS = 16, 128, 8, 4         # envs, steps per rollout, iterations, gradient epochs per update
GAMMA, LAM, CLIP, LR = 0.99, 0.95, 0.2, 3e-4

env = starling.VecEnv("obstacles-5", num_envs=E, max_time_s=10.0, seed=0)
D, A = env.obs_dim, env.single_action_space.shape[0]   # 82, 3


def mlp(out):
    return nn.Sequential(nn.Linear(D, 64), nn.Tanh(), nn.Linear(64, 64), nn.Tanh(), nn.Linear(64, out))


actor, critic = mlp(A), mlp(1)
log_std = nn.Parameter(torch.full((A,), -0.5))
opt = torch.optim.Adam([*actor.parameters(), *critic.parameters(), log_std], lr=LR)


def policy(o):  # Gaussian, no tanh: the env clips each action component to [-1, 1]
    return torch.distributions.Normal(actor(o), log_std.exp())


obs, info = env.reset()
obs, active = torch.as_tensor(obs), torch.as_tensor(info["active"])
for it in range(ITERS):
    B = {k: [] for k in ("obs", "act", "logp", "rew", "valid", "term", "trunc", "next_obs")}
    episodes = []
    for t in range(T):
        with torch.no_grad():
            dist = policy(obs)
            act = dist.sample()
        next_obs, rew, term, trunc, info = env.step(act.numpy())
        # A transition counts if the drone acted in it: info["active"] of the step before (false
        # after its episode ended, so an autoreset step, which ignores the actions, never counts).
        valid = active
        for k, v in (("obs", obs), ("act", act), ("logp", dist.log_prob(act).sum(-1)), ("rew", rew),
                     ("valid", valid), ("term", term), ("trunc", trunc), ("next_obs", next_obs)):
            B[k].append(torch.as_tensor(v))
        episodes += info.get("episodes", [])
        obs, active = torch.as_tensor(next_obs), torch.as_tensor(info["active"])
    B = {k: torch.stack(v) for k, v in B.items()}            # (T, E, N, ...)
    B["rew"] = B["rew"].float()
    m = B["valid"]

    with torch.no_grad():                                    # GAE, per drone
        v, nv = critic(B["obs"]).squeeze(-1), critic(B["next_obs"]).squeeze(-1)
        # truncated: bootstrap from the final observation; terminated: no bootstrap
        delta = B["rew"] + GAMMA * nv * (~B["term"]) - v
        cont = ~(B["term"] | B["trunc"])
        adv, last = torch.zeros_like(delta), torch.zeros_like(delta[0])
        for t in reversed(range(T)):
            last = delta[t] + GAMMA * LAM * cont[t] * last
            adv[t] = last
        ret = adv + v
        adv = (adv - adv[m].mean()) / (adv[m].std() + 1e-8)

    for _ in range(EPOCHS):                                  # one PPO-clip update on the rollout
        ratio = (policy(B["obs"]).log_prob(B["act"]).sum(-1) - B["logp"]).exp()
        pg = -torch.min(ratio * adv, ratio.clamp(1 - CLIP, 1 + CLIP) * adv)[m].mean()
        vf = (critic(B["obs"]).squeeze(-1) - ret)[m].pow(2).mean()
        opt.zero_grad()
        (pg + 0.5 * vf).backward()
        nn.utils.clip_grad_norm_(opt.param_groups[0]["params"], 1.0)
        opt.step()

    done_txt = ""
    if episodes:
        mt = [e["metrics"] for e in episodes]
        done_txt = (f", {len(mt)} episodes ended: success {np.mean([x['success_rate'] for x in mt]):.2f}"
                    f" collision {np.mean([x['collision_rate'] for x in mt]):.2f}")
    print(f"iter {it}: mean reward {B['rew'][m].mean():+.4f} over {int(m.sum())} live drone-steps "
          f"(of {m.numel()}), pg {pg.item():+.4f} vf {vf.item():.4f}{done_txt}")
