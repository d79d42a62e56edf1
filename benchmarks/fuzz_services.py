"""Fuzz every key a service subscribes to or answers with malformed messages (lab/attacks.py says how);
check that every service stays up, acts on none and counts each one as rejected. It runs the
fuzz tests with a larger count (the default test run sends fewer messages per key).

    python -m benchmarks.fuzz_services --count 10000        # the long run: ~10k per key
"""
import argparse

from benchmarks.scaled_tests import run_scaled


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=10000, help="malformed messages per key")
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    raise SystemExit(run_scaled("tests/integration/test_fuzz.py",
                                {"AHL_FUZZ_COUNT": args.count, "AHL_FUZZ_SEED": args.seed}))


if __name__ == "__main__":
    main()
