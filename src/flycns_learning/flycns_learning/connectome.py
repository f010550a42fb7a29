"""The connectome-derived directional prior p_bio (paper §III-D, eq. 9-10).

r_d = effective_rank(W_d) = exp(-sum_j q_j log q_j), q_j = sigma_j / sum_l sigma_l (the normalized
singular spectrum); p_bio = (r_up, r_down) / (r_up + r_down).

PROVENANCE of the default: the paper reports p_bio = (0.5544605, 0.4455395) for W_up (3 x 16,
leg sensory groups -> 16 ascending super-clusters) and W_down (16 x 3, descending super-clusters
-> leg motor groups) extracted from the BANC connectome with a frozen type-balanced protocol.
The matrices themselves are not published with the paper, so the value is shipped as given
(P_BIO) and scripts/connectome_prior recomputes it from CSV matrices.
"""
from __future__ import annotations

import numpy as np

P_BIO = (0.5544605, 0.4455395)  # (ascending, descending), paper §III-D


def effective_rank(w: np.ndarray) -> float:
    s = np.linalg.svd(np.asarray(w, dtype=np.float64), compute_uv=False)
    s = s[s > 0]
    q = s / s.sum()
    return float(np.exp(-(q * np.log(q)).sum()))


def p_bio_from_matrices(w_up: np.ndarray, w_down: np.ndarray) -> tuple[float, float]:
    r_up, r_down = effective_rank(w_up), effective_rank(w_down)
    return r_up / (r_up + r_down), r_down / (r_up + r_down)
