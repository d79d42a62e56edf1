"""Simulator service."""
from services.sim.core import SimConfig, Simulator

__all__ = ["SimConfig", "Simulator"]
