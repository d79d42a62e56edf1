"""What a newcomer runs first: every command's --help, and the fast tier on a fresh machine's empty caches."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

# Every program a user starts: the services, the lab tools and the benchmarks (README, docs/).
COMMANDS = [
    ["services.sim"], ["services.pid"], ["services.router"], ["services.collector"], ["services.model_server"],
    ["services.interaction"], ["services.virtual_human"], ["services.recorder"], ["services.recorder.replay"],
    ["lab.trainer"], ["lab.trainer", "report"], ["lab.trainer", "train"], ["lab.trainer", "cv"], ["lab.trainer", "sign"],
    ["lab.trainer", "payload-section"],
    ["lab.handling"], ["lab.datacheck"], ["lab.friction_band"], ["lab.payload_estimate"],
    ["lab.pid_settling"], ["lab.screenshot"], ["lab.hog"],
    ["benchmarks.attack_suite"], ["benchmarks.bench_collect"], ["benchmarks.bench_foundation"],
    ["benchmarks.bench_guiding"], ["benchmarks.bench_handling"], ["benchmarks.bench_learning"],
    ["benchmarks.bench_payload"], ["benchmarks.bench_recorder"], ["benchmarks.bench_scale"],
    ["benchmarks.fuzz_services"], ["benchmarks.pingpong"], ["benchmarks.soak"],
]


def test_every_command_answers_help():
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    procs = [(cmd, subprocess.Popen([sys.executable, "-m", *cmd, "--help"], cwd=ROOT, env=env, text=True,
                                    stdout=subprocess.PIPE, stderr=subprocess.STDOUT)) for cmd in COMMANDS]
    failed = []
    for cmd, p in procs:
        try:
            out, _ = p.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            p.kill()
            out, _ = p.communicate()
        if p.returncode != 0 or "usage" not in out.lower():
            failed.append((" ".join(cmd), p.returncode, out[-500:]))
    assert not failed, failed


@pytest.mark.parametrize("tests", [["tests/unit/test_report.py", "tests/unit/test_payload_report.py",
                                    "tests/unit/test_handling_results_render.py"]])
def test_the_fast_tier_passes_on_empty_caches(tmp_path, tests):
    """The unit tests that draw figures, as on a fresh machine: no matplotlib font cache, no
    pytest cache (the first use of matplotlib runs fc-list, which the fast tier's rule refuses
    inside a test)."""
    env = {**os.environ, "MPLCONFIGDIR": str(tmp_path / "mpl"), "XDG_CACHE_HOME": str(tmp_path / "cache"),
           "PYTEST_ADDOPTS": ""}
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "not integration",
                        *tests], cwd=ROOT, env=env, text=True, capture_output=True, timeout=600)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-2000:]
    assert list((tmp_path / "mpl").glob("fontlist*.json")), "the font cache was built here, from empty"
