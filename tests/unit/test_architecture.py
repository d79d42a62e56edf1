"""The layout's rules (docs/architecture.md), checked on the source tree itself."""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SERVICES = sorted(p for p in (ROOT / "services").iterdir() if p.is_dir() and not p.name.startswith("_"))


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    out = set()
    for n in ast.walk(tree):
        if isinstance(n, ast.Import):
            out.update(a.name for a in n.names)
        elif isinstance(n, ast.ImportFrom) and n.module and n.level == 0:
            out.add(n.module)
    return out


def _files(*dirs: str):
    for d in dirs:
        yield from sorted((ROOT / d).rglob("*.py"))


def test_a_service_imports_shared_and_itself_only():
    bad = []
    for svc in SERVICES:
        for f in svc.rglob("*.py"):
            for m in _imports(f):
                top, *rest = m.split(".")
                if top in ("lab", "benchmarks", "tests") or (top == "services" and rest and rest[0] != svc.name):
                    bad.append(f"{f.relative_to(ROOT)} imports {m}")
    assert not bad, bad


def test_shared_imports_no_service_and_no_offline_code():
    bad = [f"{f.relative_to(ROOT)} imports {m}" for f in _files("shared") for m in _imports(f)
           if m.split(".")[0] in ("services", "lab", "benchmarks", "tests")]
    assert not bad, bad


def test_tests_and_lab_never_import_benchmarks():
    bad = [f"{f.relative_to(ROOT)} imports {m}" for f in _files("tests", "lab") for m in _imports(f)
           if m.split(".")[0] == "benchmarks"]
    assert not bad, bad


def test_every_service_main_runs_on_the_shared_frame():
    mains = [svc / "main.py" for svc in SERVICES] + [ROOT / "services" / "recorder" / "replay.py"]
    for f in mains:
        tree = ast.parse(f.read_text())
        classes = [n for n in tree.body if isinstance(n, ast.ClassDef)
                   and any(getattr(b, "id", None) == "Service" for b in n.bases)]
        calls = {n.func.id for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)}
        assert classes, f"{f.relative_to(ROOT)}: no Service subclass"
        assert {"parse", "serve"} <= calls, f"{f.relative_to(ROOT)}: does not use shared.service.parse/serve"
        assert "shared.service" in _imports(f)


def test_a_service_core_has_no_zenoh_rerun_or_clock():
    for svc in SERVICES:
        core = svc / "core.py"
        if not core.exists():
            continue
        mods = {m.split(".")[0] for m in _imports(core)}
        assert not mods & {"zenoh", "rerun", "time"}, f"{core.relative_to(ROOT)} imports {mods & {'zenoh', 'rerun', 'time'}}"


def test_no_key_string_outside_shared_keys():
    """Key expressions are built in shared/keys.py only: no other code holds a string literal that
    starts with the namespace (docstrings and comments may name keys)."""
    bad = []
    for f in _files("services", "shared", "lab", "benchmarks", "deploy"):
        if f == ROOT / "shared" / "keys.py":
            continue
        tree = ast.parse(f.read_text())
        docs = {id(n.body[0].value) for n in ast.walk(tree)
                if isinstance(n, (ast.Module, ast.FunctionDef, ast.ClassDef, ast.AsyncFunctionDef))
                and n.body and isinstance(n.body[0], ast.Expr) and isinstance(n.body[0].value, ast.Constant)}
        for n in ast.walk(tree):
            if isinstance(n, ast.Constant) and isinstance(n.value, str) and id(n) not in docs \
                    and n.value.startswith("ahl/"):
                bad.append(f"{f.relative_to(ROOT)}:{n.lineno}: {n.value!r}")
    assert not bad, bad
