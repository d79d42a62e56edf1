"""The attack suite's long run: tests/integration/test_attacks.py with ten times its counts (seeded;
lab/attacks.py says what each attack sends). The default test run uses AHL_ATTACK_SCALE=1.

    python -m benchmarks.attack_suite                # scale 10
    python -m benchmarks.attack_suite --scale 30 --seed 3
"""
import argparse

from benchmarks.scaled_tests import run_scaled


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", type=int, default=10, help="multiple of the default run's counts")
    ap.add_argument("--seed", type=int, default=11)
    args = ap.parse_args()
    raise SystemExit(run_scaled("tests/integration/test_attacks.py",
                                {"AHL_ATTACK_SCALE": args.scale, "AHL_ATTACK_SEED": args.seed}))


if __name__ == "__main__":
    main()
