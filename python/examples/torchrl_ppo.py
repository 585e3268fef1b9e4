"""Starling's obstacles-5 trained with TorchRL: PettingZooWrapper + Collector + ClipPPOLoss (masked:
drones leave the episode when they arrive or collide). Checked with torchrl 0.15.0, tensordict
0.15.7, torch 2.15 on the CPU: `pip install torchrl ./python`, then `python python/examples/torchrl_ppo.py`."""
import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torchrl.collectors import Collector  # SyncDataCollector before torchrl 0.15
from torchrl.envs import PettingZooWrapper
from torchrl.envs.utils import check_env_specs
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal
from torchrl.objectives import ClipPPOLoss, ValueEstimators

import starling

torch.manual_seed(0)
torch.set_num_threads(1)
# metrics_in_infos=False: the infos keep the keys they had at reset (TorchRL builds its
# spec from them); the episode metrics stay readable as pz.episode_metrics.
pz = starling.parallel_env("obstacles-5", max_time_s=10.0, seed=0, metrics_in_infos=False)
# use_mask: drones leave the episode; done_on_any=False: reset when *all* drones are done
env = PettingZooWrapper(pz, use_mask=True, done_on_any=False)
print("group_map:", env.group_map)
check_env_specs(env)

G = "drone"  # the group: drone_0..drone_4 stacked, so one network is shared by all drones
obs_dim = env.observation_spec[G, "observation"].shape[-1]
act_spec = env.full_action_spec[G, "action"]
actor_net = torch.nn.Sequential(MLP(in_features=obs_dim, out_features=2 * 3, num_cells=[64, 64]), NormalParamExtractor())
policy = ProbabilisticActor(
    TensorDictModule(actor_net, in_keys=[(G, "observation")], out_keys=[(G, "loc"), (G, "scale")]),
    spec=act_spec, in_keys=[(G, "loc"), (G, "scale")], out_keys=[(G, "action")],
    distribution_class=TanhNormal, distribution_kwargs={"low": -1.0, "high": 1.0},
    return_log_prob=True, log_prob_key=(G, "sample_log_prob"),
)
critic = TensorDictModule(MLP(in_features=obs_dim, out_features=1, num_cells=[64, 64]),
                          in_keys=[(G, "observation")], out_keys=[(G, "state_value")])

loss = ClipPPOLoss(policy, critic, clip_epsilon=0.2, entropy_coeff=0.01, normalize_advantage=False)
loss.set_keys(reward=(G, "reward"), action=(G, "action"), value=(G, "state_value"),
              done=(G, "done"), terminated=(G, "terminated"), sample_log_prob=(G, "sample_log_prob"),
              advantage=(G, "advantage"), value_target=(G, "value_target"))
loss.loss_mask_key = (G, "mask")  # pre-step mask: the drone was flying when it acted
loss.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
optim = torch.optim.Adam(loss.parameters(), lr=3e-4)

collector = Collector(env, policy, frames_per_batch=2000, total_frames=10_000)
for it, batch in enumerate(collector):
    with torch.no_grad():
        loss.value_estimator(batch, params=loss.critic_network_params, target_params=loss.target_critic_network_params)
    mask = batch[G, "mask"]
    adv = batch[G, "advantage"]  # normalise over live drones only
    batch[G, "advantage"] = (adv - adv[mask].mean()) / (adv[mask].std() + 1e-8)
    for epoch in range(4):
        out = loss(batch)
        total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
        optim.zero_grad()
        total.backward()
        torch.nn.utils.clip_grad_norm_(loss.parameters(), 1.0)
        optim.step()
    r = batch["next", G, "reward"].squeeze(-1)
    print(f"iter {it}: batch {tuple(batch.batch_size)} x {mask.shape[-1]} drones, live drone-steps {int(mask.sum())}, "
          f"mean reward (live) {r[mask].mean():+.4f}, episodes ended {int(batch['next', 'done'].sum())}, "
          f"loss_objective {out['loss_objective']:+.4f} loss_critic {out['loss_critic']:.4f} loss_entropy {out['loss_entropy']:+.4f}")
collector.shutdown()
