"""Stable-baselines3 training and evaluation against AsymBiped-v0."""
