import numpy as np
import pytest

from flycns_bridge.bus_spec import LIMB_NAMES, NUM_LIMBS
from flycns_sim.observation import (
    GLOBAL_OBS_DIM,
    LIMB_OBS_DIM,
    STATE_DIM,
    merge_observation,
    split_observation,
)


def test_split_then_merge_round_trips_numpy_batches():
    state = np.random.default_rng(0).normal(size=(5, 7, STATE_DIM)).astype(np.float32)
    limb, global_ = split_observation(state)
    assert limb.shape == (5, 7, NUM_LIMBS, LIMB_OBS_DIM) and global_.shape == (5, 7, GLOBAL_OBS_DIM)
    np.testing.assert_array_equal(merge_observation(limb, global_), state)


def test_split_then_merge_round_trips_torch_tensors():
    torch = pytest.importorskip("torch")
    state = torch.randn(3, STATE_DIM)
    limb, global_ = split_observation(state)
    assert isinstance(limb, torch.Tensor) and limb.shape == (3, NUM_LIMBS, LIMB_OBS_DIM)
    assert torch.equal(merge_observation(limb, global_), state)


def test_each_limb_gets_its_own_joints_and_global_gets_body_and_command():
    state = np.arange(STATE_DIM, dtype=np.float64)
    limb, global_ = split_observation(state)
    for i, name in enumerate(LIMB_NAMES):
        joints = [3 * i, 3 * i + 1, 3 * i + 2]
        expected = np.concatenate([9 + np.array(joints), 21 + np.array(joints), 33 + np.array(joints)])
        np.testing.assert_array_equal(limb[i], expected, err_msg=name)
    np.testing.assert_array_equal(global_, list(range(9)) + [45, 46, 47])
