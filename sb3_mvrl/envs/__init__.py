"""Partially observed variants of continuous-control tasks (filled in by the envs module)."""
