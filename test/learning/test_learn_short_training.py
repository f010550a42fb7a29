"""A CI-size PPO run from scratch on the real Go1 env: the per-step reward must rise.

About a minute on 2 cores. The reward is clipped at 0 and a fresh policy falls within a few
dozen steps, so early on the per-step reward is tiny; staying up longer raises it quickly.
"""
import numpy as np
import pytest

from flycns_learning.config import default_config
from flycns_learning.runner import Trainer


def test_scratch_ppo_raises_the_reward_on_go1(tmp_path):
    pytest.importorskip("flycns_sim.env")
    cfg = default_config("central", out_dir=str(tmp_path), total_steps=10**9, seed=0, env_threads=2)
    cfg.ppo.num_envs, cfg.ppo.unroll = 256, 20
    t = Trainer(cfg, log=lambda s: None)
    rows = [t.iterate() for _ in range(30)]
    t.env.close()
    rewards = np.array([r["reward"] for r in rows])
    first, last = rewards[:5].mean(), rewards[-5:].mean()
    assert last > 1.5 * first, rewards
