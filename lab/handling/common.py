"""What the hand-guiding experiments share: the robot profile's places and settings, a log line,
the data and models they need.

Every command runs on one robot profile (``--profile ideal|ur5``, shared/ur5/profiles.py): the
simulator and the PID of its stacks run on it, the interaction service runs with the profile's
hand-guiding settings (deploy/config/handling.toml for ur5, handling-<profile>.toml otherwise, the
files the demo uses), and its outputs are per profile:

    data/<profile>/<preset>                    datasets (the collector's presets; attach_<name>_uniform)
    models/experiments/<profile>/uniform_*kg   fixed ELMs for drift, fig5, friction, thresholds
    models/table4/<profile>/thresholds_*kg.json   the Table IV thresholds
    models/attach/<profile>/<scenario>         the attachment models
    runs/experiments/<name>_<profile>.json     raw results
    docs/img/<name>_<profile>.png              figures

Datasets are collected through the real services (a lockstep stack + the collector), models trained
with the trainer's CLI, both as a user would.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lab.harness import Stack
from services.interaction.core import DEFAULT_THRESHOLDS_NM
from shared.config import REPO_ROOT, require

PROFILES = ("ideal", "ur5")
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


def add_profile_arg(parser, cls) -> None:
    """--profile, its default the profile field's of the command's config cls."""
    parser.add_argument("--profile", choices=PROFILES, default=cls.profile,
                        help="robot profile of the stacks (shared/ur5/profiles.py) and of the outputs")


def require_profile(profile: str) -> None:
    require(profile in PROFILES, f"profile must be one of {PROFILES}, got {profile!r}")


# --- per-profile places ---------------------------------------------------------------------------
def data_dir(profile: str, name: str) -> Path:
    return REPO_ROOT / "data" / profile / name


def experiment_models(profile: str) -> Path:
    return REPO_ROOT / "models" / "experiments" / profile


def table4_dir(profile: str) -> Path:
    return REPO_ROOT / "models" / "table4" / profile


def attach_models(profile: str) -> Path:
    return REPO_ROOT / "models" / "attach" / profile


def run_path(name: str, profile: str) -> Path:
    return RUN_DIR / f"{name}_{profile}.json"


def img_path(name: str, profile: str) -> Path:
    return IMG_DIR / f"{name}_{profile}.png"


# --- the profile's hand-guiding settings ---------------------------------------------------------
def settings_file(profile: str) -> Path:
    """The demo's settings for the profile (deploy/demo_handling.sh picks the same file)."""
    name = "handling.toml" if profile == "ur5" else f"handling-{profile}.toml"
    return REPO_ROOT / "deploy" / "config" / name


def handling_settings(profile: str) -> dict:
    """The [interaction] section of the profile's settings file (friction_mode "off" when unset)."""
    data = tomllib.loads(settings_file(profile).read_text())
    s = dict(data.get("interaction", {}))
    s.setdefault("friction_mode", "off")
    sim = data.get("sim", {}).get("profile", profile)
    require(sim == profile, f"{settings_file(profile)}: [sim] profile {sim!r}, expected {profile!r}")
    return s


def profile_thresholds(profile: str) -> np.ndarray:
    return np.asarray(handling_settings(profile).get("thresholds_nm", DEFAULT_THRESHOLDS_NM), float)


def interaction_extra(profile: str, friction_mode: str | None = None) -> list:
    """Flags that run an interaction service with the profile's settings (gains, rate limits, lead,
    friction mode; the thresholds, model and trust key are given by Stack.start_interaction), and
    optionally another friction mode."""
    extra = ["--settings", settings_file(profile)]
    if friction_mode is not None:
        extra += ["--friction-mode", friction_mode]
    return extra


# --- data and models ------------------------------------------------------------------------------
def _py(*args):
    return subprocess.run([sys.executable, *map(str, args)], cwd=REPO_ROOT, check=True)


def collect(out: Path, scenario: str = "", preset: str = "fixed_0kg", generator: str = "uniform", count: int = 4096,
            values_per_joint: int = 4, arms: int = 64, profile: str = "ideal") -> Path:
    """A dataset through the real services: lockstep sim (+ scenario) + PID on the profile + the collector;
    two-sided on an arm with joint friction (every profile but ideal), as deploy/collect.sh collects."""
    sides = 1 if profile == "ideal" else 2
    stack = Stack(arms=arms, scenario=scenario, realtime=False, sid=f"c{scenario or 'none'}", profile=profile)
    try:
        _py("-m", "services.collector", "--connect", stack.hub.endpoint, "--preset", preset, "--generator", generator,
            "--count", count, "--values-per-joint", values_per_joint, "--dataset-dir", out, "--min-samplers", 1,
            "--progress-period-s", 10, "--sides", sides)
    finally:
        stack.close()
    return out


def _rows(data: Path) -> int:
    try:
        return int(json.loads((data / "manifest.json").read_text())["counts"]["rows"])
    except (OSError, KeyError, ValueError):
        return 0


def train_fixed(data: Path, out: Path, hidden=1500, ridge_lambda=1e-5):
    """A fixed ELM, signed with its directory's model.key (made when missing): the interaction
    service loads signed models only."""
    key = Path(out).parent / "model.key"
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    _py("-m", "lab.trainer", "keygen", "--key", key, "--if-missing")
    _py("-m", "lab.trainer", "train", "--kind", "fixed", "--data", data, "--out", out,
        "--hidden", hidden, "--ridge-lambda", ridge_lambda, "--sign-key", key)


def two_sided(data: Path) -> bool:
    try:
        return int(json.loads((data / "manifest.json").read_text())["config"].get("sides", 1)) == 2
    except (OSError, KeyError, ValueError, AttributeError):
        return False


def train_band(datas, out: Path, hidden=300, ridge_lambda=1e-4):
    """The friction band model (kind friction_band) of two-sided datasets, signed like train_fixed."""
    key = Path(out).parent / "model.key"
    _py("-m", "lab.trainer", "keygen", "--key", key, "--if-missing")
    _py("-m", "lab.trainer", "train", "--kind", "friction_band", "--data", *datas, "--out", out,
        "--hidden", hidden, "--ridge-lambda", ridge_lambda, "--sign-key", key)


@dataclass(frozen=True)
class ModelsConfig:
    """`python -m lab.handling models`."""
    profile: str = field(default="ur5", metadata={"help": "robot profile"})
    collect: bool = field(default=False, metadata={"help": "collect anew even when the datasets are there"})
    count: int = field(default=4096, metadata={"help": "collect when fewer rows than this are there"})
    hidden: int = field(default=1500, metadata={"help": "hidden units of the fixed ELMs"})

    def __post_init__(self):
        require_profile(self.profile)
        require(self.count >= 1 and self.hidden >= 1, "count and hidden must be >= 1")


def cmd_models(cfg: ModelsConfig) -> int:
    """Uniform-posture datasets (the collector presets, shared with the learning report; collected
    when missing or smaller than --count, two-sided on friction profiles) and fixed models for drift,
    fig5, friction and thresholds; on two-sided data also the friction band model of both."""
    out_dir = experiment_models(cfg.profile)
    out_dir.mkdir(parents=True, exist_ok=True)
    datas = []
    for name in ("uniform_0kg", "uniform_1kg"):
        data = data_dir(cfg.profile, name)
        if cfg.collect or _rows(data) < cfg.count or (cfg.profile != "ideal" and not two_sided(data)):
            log(f"{cfg.profile}: collect {name} (preset: uniform postures)")
            collect(data, "", name, "uniform", cfg.count, profile=cfg.profile)
        train_fixed(data, out_dir / name, cfg.hidden)
        datas.append(data)
    if all(two_sided(d) for d in datas):
        train_band(datas, out_dir / "friction_band")
    return 0
