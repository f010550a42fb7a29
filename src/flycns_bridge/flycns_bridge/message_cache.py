"""Receiver-side message caches of the FlyCNS bus (paper eq. 8) and the age signal.

One cache per (receiver, channel): the coordinator holds the four ascending caches, each limb
holds its own descending cache.

  update:  m_bar_t = g_t * m_t + (1 - g_t) * m_bar_{t-1}
           age_t   = 0 if g_t else min(age_{t-1} + 1, AGE_CAP)

Episode start ("never received"): the cache is all zeros and the age is AGE_CAP. With FULL (and
every method's step 0 under the curriculum floor p_min = 1) the first update sets age 0.

Age encoding fed to the networks (done INSIDE the exported artifacts; callers pass the raw age
in control steps as a float): ``encode_age(age) = min(age, AGE_CAP) / AGE_CAP`` in [0, 1], so
1.0 means "AGE_CAP steps or more old, or never received".

The functions work on numpy arrays and on torch tensors (training keeps gradients flowing into
the freshly sent message m_t only; the stored previous cache is a constant).
"""
from __future__ import annotations

import numpy as np

from .bus_spec import NUM_LIMBS, PAYLOAD_FLOATS

AGE_CAP = 16.0  # steps; = the 4-bit sequence-number period of the packet header


def initial_cache(batch: int, num_channels: int = NUM_LIMBS, dim: int = PAYLOAD_FLOATS):
    """Episode-start cache (zeros, float32) and age (AGE_CAP, float32): shapes (B, C, D), (B, C)."""
    return (
        np.zeros((batch, num_channels, dim), dtype=np.float32),
        np.full((batch, num_channels), AGE_CAP, dtype=np.float32),
    )


def update_cache(cache, age, msg, g):
    """One step of eq. 8 for a batch of channels.

    cache, msg: (..., D); age, g: (...) with g in {0, 1} (bool or float). Returns (new_cache,
    new_age) and does not modify its inputs. numpy or torch alike.
    """
    if isinstance(cache, np.ndarray):
        gf = np.asarray(g, dtype=cache.dtype)
        return gf[..., None] * msg + (1.0 - gf[..., None]) * cache, update_age(age, gf)
    gf = g.to(cache.dtype)
    return gf.unsqueeze(-1) * msg + (1.0 - gf.unsqueeze(-1)) * cache, update_age(age, gf)


def update_age(age, g):
    """The age half of eq. 8: 0 where g sent, else min(age + 1, AGE_CAP); numpy or torch.

    A sender keeps its own channel's age with it (flycns_bridge.agents): in lockstep that record
    equals the receiver's cache age, without a bit on the bus."""
    if isinstance(age, np.ndarray):
        return np.where(np.asarray(g) > 0.5, 0.0, np.minimum(age + 1.0, AGE_CAP)).astype(age.dtype)
    return (1.0 - g.to(age.dtype)) * (age + 1.0).clamp(max=AGE_CAP)


def encode_age(age):
    """Network input for an age in steps: min(age, AGE_CAP) / AGE_CAP (numpy or torch)."""
    if isinstance(age, np.ndarray):
        return np.minimum(age, AGE_CAP) / AGE_CAP
    return age.clamp(max=AGE_CAP) / AGE_CAP
