"""Baselines of the paper's comparison, each a real pipeline: centralized 3DGS, Fed3DGS-style cloud-device fusion."""
