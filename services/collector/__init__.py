"""Collector service."""
from services.collector.core import PRESETS, CollectorConfig, SettleTracker, WorkQueue, plan

__all__ = ["PRESETS", "CollectorConfig", "SettleTracker", "WorkQueue", "plan"]
