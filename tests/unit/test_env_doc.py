"""Every AHL_* environment variable a script or program reads is in docs/deploy.md's table."""
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DOC = (ROOT / "docs" / "deploy.md").read_text()


def _used() -> set[str]:
    names = set()
    for folder in ("deploy", "services", "shared", "lab", "benchmarks", "tests"):
        for path in (ROOT / folder).rglob("*"):
            if path.suffix in (".sh", ".py", "") and path.is_file() and "__pycache__" not in path.parts:
                try:
                    names |= set(re.findall(r"\bAHL_[A-Z_]+[A-Z]\b", path.read_text()))
                except UnicodeDecodeError:
                    continue
    return names


def test_every_environment_variable_is_documented():
    used = _used()
    assert {"AHL_HUB_PORT", "AHL_RUN_DIR", "AHL_PYTHON", "AHL_HUB"} <= used
    missing = sorted(n for n in used if f"`{n}`" not in DOC)
    assert not missing, missing
