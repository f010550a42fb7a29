"""State messages carry the limb and global vectors in the order of the one observation split."""
from types import SimpleNamespace

import numpy as np

from flycns_bridge import state_msgs
from flycns_sim.observation import merge_observation, split_observation


def test_messages_round_trip_the_split_of_a_state_vector():
    state = np.random.default_rng(0).standard_normal(48).astype(np.float32)
    limb, glob = split_observation(state)
    limb_msgs = [state_msgs.fill_limb_state(SimpleNamespace(), limb[i]) for i in range(4)]
    body = state_msgs.fill_body_state(SimpleNamespace(), glob)
    rebuilt = merge_observation(np.stack([state_msgs.limb_obs(m) for m in limb_msgs]), state_msgs.global_obs(body))
    np.testing.assert_array_equal(rebuilt, state)
    np.testing.assert_array_equal(body.command, state[45:48])
    np.testing.assert_array_equal(limb_msgs[2].joint_pos, state[9 + 6:9 + 9])
