"""Run one integration test module of the suite with larger counts, set through its environment
variables (the long runs of benchmarks.fuzz_services and benchmarks.attack_suite)."""
import os


def run_scaled(test_file: str, env: dict) -> int:
    import pytest
    os.environ.update({k: str(v) for k, v in env.items()})
    return pytest.main(["-q", "-s", "-p", "no:cacheprovider", test_file])
