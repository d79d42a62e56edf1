"""Interaction service: equilibrium-model hand guiding (paper Fig. 3) with payload inference."""
from services.interaction.core import InteractionConfig, InteractionCore, TickResult  # noqa: F401
