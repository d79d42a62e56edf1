"""What the hand-guiding experiments share: output places, a log line, the data and models they need.

Datasets are collected through the real services (a lockstep stack + the collector), models trained
with the trainer's CLI, both as a user would.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from lab.harness import Stack
from services.interaction.core import DEFAULT_THRESHOLDS_NM
from shared.config import REPO_ROOT

RUN_DIR = REPO_ROOT / "runs" / "experiments"
IMG_DIR = REPO_ROOT / "docs" / "img"
DEFAULT_T = np.asarray(DEFAULT_THRESHOLDS_NM)


def log(*a):
    print(time.strftime("%H:%M:%S"), *a, flush=True)


def load_avg() -> str:
    try:
        return Path("/proc/loadavg").read_text().split()[0]
    except OSError:
        return "?"


def _py(*args):
    return subprocess.run([sys.executable, *map(str, args)], cwd=REPO_ROOT, check=True)


def collect(out: Path, scenario: str = "", preset: str = "fixed_0kg", generator: str = "uniform", count: int = 4096,
            values_per_joint: int = 4, arms: int = 64) -> Path:
    """A dataset through the real services: lockstep sim (+ scenario) + PID + the collector."""
    stack = Stack(arms=arms, scenario=scenario, realtime=False, sid=f"c{scenario or 'none'}")
    try:
        _py("-m", "services.collector", "--connect", stack.hub, "--preset", preset, "--generator", generator,
            "--count", count, "--values-per-joint", values_per_joint, "--dataset-dir", out, "--min-samplers", 1,
            "--progress-period-s", 10)
    finally:
        stack.close()
    return out


def _rows(data: Path) -> int:
    try:
        return int(json.loads((data / "manifest.json").read_text())["counts"]["rows"])
    except (OSError, KeyError, ValueError):
        return 0


def train_fixed(data: Path, out: Path, hidden=1500, ridge_lambda=1e-5):
    _py("-m", "lab.trainer", "train", "--kind", "fixed", "--data", data, "--out", out,
        "--hidden", hidden, "--ridge-lambda", ridge_lambda)


def cmd_models(a) -> int:
    """Uniform-posture datasets and fixed models for the drift and Fig. 5 experiments (no attachment)."""
    out_dir = REPO_ROOT / "models" / "experiments"
    out_dir.mkdir(parents=True, exist_ok=True)
    for name in ("uniform_0kg", "uniform_1kg"):   # the collector presets, shared with the learning report
        data = REPO_ROOT / "data" / name
        if a.collect or _rows(data) < a.count:
            log(f"collect {name} (preset: uniform postures)")
            collect(data, "", name, "uniform", a.count)
        train_fixed(data, out_dir / name, a.hidden)
    return 0
