"""PID controller service."""
from services.pid.core import PidConfig, PidCore

__all__ = ["PidConfig", "PidCore"]
