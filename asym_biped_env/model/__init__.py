"""Kinematics, dynamics D(q) ddq + H(q, dq) = B u, and the impact map of the biped."""

from asym_biped_env.model.biped import N_Q, N_U, BipedModel, ImpactResult, Stance

__all__ = ["BipedModel", "ImpactResult", "Stance", "N_Q", "N_U"]
