"""Fuzz every key a service subscribes to or answers with malformed messages (lab/attacks.py says how);
check that every service stays up, acts on none and counts each one as rejected. It runs the
fuzz tests with a larger count (the default test run sends fewer messages per key).

    python -m benchmarks.fuzz_services --count 10000        # the long run: ~10k per key
"""
import argparse


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=10000, help="malformed messages per key")
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    import os
    import pytest
    os.environ["AHL_FUZZ_COUNT"] = str(args.count)
    os.environ["AHL_FUZZ_SEED"] = str(args.seed)
    raise SystemExit(pytest.main(["-q", "-s", "-p", "no:cacheprovider", "tests/integration/test_fuzz.py"]))


if __name__ == "__main__":
    main()
