"""Offline training of FlyCNS policies: modular actor, NeuroRoute gates, Lagrangian budget, connectome prior, PPO, distillation and per-node export."""
