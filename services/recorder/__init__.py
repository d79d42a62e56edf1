"""Recorder service: the system's keys streamed to Rerun; replay of recordings onto Zenoh."""
from services.recorder.core import SIGNALS, RecorderConfig, RecorderCore, Signal

__all__ = ["SIGNALS", "RecorderConfig", "RecorderCore", "Signal"]
