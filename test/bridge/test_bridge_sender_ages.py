"""The senders' own records of their channels' ages (flycns_bridge.agents), which routers that
see their channel's age are given: the cache's age rule, reset with each episode, and a packet
the node's hard budget cap refused counts as not sent."""
import numpy as np
import pytest
import torch

from flycns_bridge.agents import router_ages
from flycns_bridge.gating import GateMode, GateSpec
from flycns_bridge.message_cache import AGE_CAP, update_age, update_cache
from flycns_bridge.policy import load_policy
from flycns_learning.export import export_policy
from flycns_learning.model import ModularDims, Policy


@pytest.fixture(scope="module")
def age_policy(tmp_path_factory):
    torch.manual_seed(1)
    folder = tmp_path_factory.mktemp("policy") / "age"
    export_policy(Policy("modular", 0.3, ModularDims(router_sees_age=True)), folder,
                  dict(method="flycns", gates=dict(mode="full")))  # every gate sends
    return load_policy(folder)


def test_the_age_rule_is_the_caches():
    age, g = np.array([[0.0, 3.0, AGE_CAP]], np.float32), np.array([[False, True, False]])
    _, cache_age = update_cache(np.zeros((1, 3, 2), np.float32), age, np.ones((1, 3, 2), np.float32), g)
    np.testing.assert_array_equal(update_age(age, g), cache_age)
    assert update_age(age, g).tolist() == [[1.0, 0.0, AGE_CAP]]
    assert update_age(torch.tensor([2.0, AGE_CAP]), torch.tensor([0.0, 0.0])).tolist() == [3.0, AGE_CAP]


def test_modules_without_the_attribute_get_no_age_argument():
    assert router_ages(object(), 5) == ()
    assert router_ages(type("M", (), {"router_sees_age": True})(), 5) == (5,)


def test_a_limbs_record_counts_its_sends_and_a_withheld_packet_as_silence(age_policy):
    limb = age_policy.limb_agent(2)
    assert limb.up_age.tolist() == [AGE_CAP]  # episode start: "never sent", as the receiver's cache
    _, send, _ = limb.ascend(np.zeros(9, np.float32), 0)
    assert send and limb.up_age.tolist() == [0.0]
    for step in (1, 2):
        limb.ascend(np.zeros(9, np.float32), step)
        limb.withhold()
    assert limb.up_age.tolist() == [2.0]
    limb.reset(1)
    assert limb.up_age.tolist() == [AGE_CAP]


def test_a_coordinators_record_withholds_only_the_refused_limb(age_policy):
    coordinator = age_policy.coordinator_agent()
    assert coordinator.down_age.tolist() == [[AGE_CAP] * 4]
    coordinator.coordinate(np.zeros(12, np.float32), 0)
    assert coordinator.down_age.tolist() == [[0.0] * 4]
    coordinator.coordinate(np.zeros(12, np.float32), 1)
    coordinator.withhold(1)
    coordinator.withhold(3)
    assert coordinator.down_age.tolist() == [[0.0, 1.0, 0.0, 1.0]]


def test_a_limbs_record_follows_a_periodic_schedules_sends(age_policy):
    limb = age_policy.limb_agent(0)
    limb.gate = GateSpec(GateMode.PERIODIC, rate=0.25)
    sent = [limb.ascend(np.zeros(9, np.float32), step)[1] for step in range(6)]
    assert sent[0] and not all(sent)
    silent_since_last = len(sent) - 1 - max(i for i, s in enumerate(sent) if s)
    assert limb.up_age.tolist() == [float(silent_since_last)]
