"""bf16 training: matrix products in bfloat16, outputs and loss terms in float32."""
import json

import pytest
import torch

from fake_env import FakeEnv
from flycns_learning.bus import BusState, StoredGates
from flycns_learning.model import Critic, Policy
from flycns_learning import precision
from flycns_learning.config import CommConfig, PPOConfig, default_config
from flycns_learning.model import ActorCritic
from flycns_learning.ppo import ppo_losses
from flycns_learning.runner import Trainer, collect_rollout
from flycns_learning.storage import compute_gae


def _rollout(precision: str, method: str = "flycns"):
    torch.manual_seed(0)
    env = FakeEnv(8)
    ac = ActorCritic(Policy("modular", 0.3), Critic(), CommConfig(method, budget=0.25, anneal_end=0.5), precision)
    obs = env.reset()
    r, *_, last_v = collect_rollout(env, ac, obs, BusState.initial(8), (env.episode_ids.copy(), env.step_in_episode.copy()),
                                    PPOConfig(unroll=6), 0.4, torch.Generator().manual_seed(0))
    compute_gae(r, last_v, 0.97, 0.95)
    return ac, r


def test_bf16_forward_keeps_value_action_mean_and_gate_logits_in_float32():
    ac, r = _rollout("bf16")
    mb = r.flatten()
    bus = BusState(mb["up_msg"], mb["up_age"], mb["down_msg"], mb["down_age"])
    mean, out = ac.act_mean(mb["state"], bus, StoredGates(mb["g_up"]), StoredGates(mb["g_down"]))
    value = ac.value(mb["priv"])
    for t in (mean, out.logit_up, out.logit_down, value):
        assert t.dtype == torch.float32
    ac.precision = "fp32"
    mean32, out32 = ac.act_mean(mb["state"], bus, StoredGates(mb["g_up"]), StoredGates(mb["g_down"]))
    assert not torch.equal(mean, mean32)  # the hidden layers really ran in bf16 ...
    torch.testing.assert_close(mean, mean32, atol=0.03, rtol=0)  # ... and stay close to float32
    torch.testing.assert_close(out.logit_up, out32.logit_up, atol=0.05, rtol=0)
    torch.testing.assert_close(value, ac.value(mb["priv"]), atol=0.05, rtol=0)


def test_bf16_loss_and_gradients_are_float32():
    ac, r = _rollout("bf16")
    loss, diag = ppo_losses(ac, r.flatten(), PPOConfig(), 0.5, 0.25, r.p_min)
    assert loss.dtype == torch.float32 and all(v.dtype == torch.float32 for v in diag.values())
    loss.backward()
    grads = [p.grad for p in list(ac.policy.parameters()) + list(ac.critic.parameters()) if p.grad is not None]
    assert grads and all(g.dtype == torch.float32 for g in grads)  # master weights stay float32


def test_compiled_loss_equals_the_eager_one():
    ac, r = _rollout("fp32")
    mb = r.flatten()
    scalars = [torch.tensor(x) for x in (0.5, 0.25, r.p_min)]
    eager, _ = ppo_losses(ac, mb, PPOConfig(), *scalars)
    compiled, _ = torch.compile(ppo_losses, dynamic=False)(ac, mb, PPOConfig(), *scalars)
    torch.testing.assert_close(compiled, eager, rtol=1e-5, atol=1e-6)


def test_unknown_precision_is_refused():
    with pytest.raises(ValueError, match="precision must be one of"):
        ActorCritic(Policy("central", 0.3), Critic(), CommConfig("central"), "fp16")


@pytest.mark.parametrize("native", [True, False])
def test_auto_precision_is_bf16_only_on_a_cpu_with_native_bf16(monkeypatch, native):
    monkeypatch.setattr(precision, "native_bf16", lambda: native)
    assert precision.resolve("auto") == ("bf16" if native else "fp32")
    assert precision.resolve("fp32") == "fp32" and precision.resolve("bf16") == "bf16"
    with pytest.raises(ValueError, match="precision must be one of"):
        precision.resolve("fp16")


def test_a_trainer_records_the_precision_it_resolved_in_its_config_and_segments(monkeypatch, tmp_path):
    monkeypatch.setattr(precision, "native_bf16", lambda: False)
    cfg = default_config("central", out_dir=str(tmp_path), total_steps=4 * 3, seed=0, compile_update=False)
    assert cfg.precision == "auto"
    cfg.ppo.num_envs, cfg.ppo.unroll, cfg.ppo.epochs, cfg.ppo.minibatches = 4, 3, 1, 1
    t = Trainer(cfg, env_factory=lambda: FakeEnv(4, seed=0), log=lambda s: None)
    assert t.cfg.precision == t.ac.precision == "fp32"
    t.run()
    assert json.loads((tmp_path / "config.json").read_text())["precision"] == "fp32"
    assert t.history["segments"][-1]["precision"] == "fp32"
