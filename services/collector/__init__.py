"""Collector service: postures to sampler stacks, samples into a dataset."""
from services.collector.core import PRESETS, CollectorConfig, WorkQueue, plan

__all__ = ["PRESETS", "CollectorConfig", "WorkQueue", "plan"]
