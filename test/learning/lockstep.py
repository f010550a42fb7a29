"""One control step of the in-process controller (exported artifacts through the per-node agents)
beside the training modules' bus_step, with the same gate spec: what the parity tests compare."""
import numpy as np
import torch

from flycns_bridge.bus_spec import Direction
from flycns_bridge.gating import GateSpec
from flycns_learning.bus import BusOut, BusState, SampledGates, bus_step
from flycns_learning.model import Policy
from flycns_sim.observation import split_observation

LIMB_BITS = np.array([1, 2, 4, 8])  # the controller's send masks: bit i = limb i sent


def both_step(ctrl, pol: Policy, bus: BusState, spec: GateSpec, ids: np.ndarray, t: int, state: torch.Tensor
              ) -> tuple[np.ndarray, dict, BusOut]:
    """(controller action, controller info, bus_step's output) for step t of the episodes `ids`."""
    a_eval, info = ctrl({"state": state.numpy()}, t)
    steps = np.full(len(ids), t)
    lo, go = split_observation(state)
    with torch.no_grad():
        out = bus_step(pol.limb, pol.coordinator, lo, go, bus, SampledGates(spec, Direction.ASCENDING, ids, steps),
                       SampledGates(spec, Direction.DESCENDING, ids, steps))
    return a_eval, info, out


def assert_same_step(a_eval: np.ndarray, info: dict, out: BusOut) -> None:
    """The same actions (float32 rounding of batch-1 against batched calls) and the same sends."""
    np.testing.assert_allclose(a_eval, out.action_mean.numpy(), rtol=0, atol=1e-6)
    np.testing.assert_array_equal(info["mask_up"], (out.g_up.numpy() * LIMB_BITS).sum(-1))
    np.testing.assert_array_equal(info["mask_down"], (out.g_down.numpy() * LIMB_BITS).sum(-1))
