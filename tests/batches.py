"""Test data shared by several test modules: a synthetic on-policy batch."""

import numpy as np
import torch

from cmaml_ros.rl.buffer import Batch
from cmaml_ros.rl.nets import GaussianPolicy


def synthetic_batch(policy: GaussianPolicy, n: int = 2000, seed: int = 0) -> Batch:
    """n samples of `policy`: rewards favour a forward action, costs a left turn (J_c = 20)."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, policy.obs_dim, generator=g)
    a, logp, obs_n = policy.act(obs, generator=g)
    adv_r = torch.randn(n, generator=g) + 2.0 * a[:, 0]  # rewards favour a forward action
    adv_c = torch.randn(n, generator=g) + 1.5 * a[:, 1]  # costs grow with turning left
    adv_r = (adv_r - adv_r.mean()) / adv_r.std()
    return Batch(
        obs_norm=obs_n.clone(),
        act=a.clone(),
        logp=logp.clone(),
        adv_r=adv_r,
        adv_c=adv_c - adv_c.mean(),
        ret_r=torch.randn(n, generator=g),
        ret_c=torch.rand(n, generator=g),
        raw_obs=obs,
        episode_returns=np.array([1.0]),
        episode_costs=np.array([20.0]),
        episode_lengths=np.array([1000.0]),
        cost_rate=0.02,
        max_episode_steps=1000,
    )
