"""Test support for the algorithms (like SB3's ``common.envs``): see :mod:`algorithms.testing.envs`."""

from algorithms.testing.envs import CorridorSwarmVecEnv, CueMemorySwarmVecEnv, ToyVecEnv, best_memoryless_return

__all__ = ["CorridorSwarmVecEnv", "CueMemorySwarmVecEnv", "ToyVecEnv", "best_memoryless_return"]
