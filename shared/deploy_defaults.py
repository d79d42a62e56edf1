"""The machine layout deploy/collect.sh uses unless told otherwise (deploy/config/collect.toml):
the benchmarks measure it by default, so their figures are those of the deployed configuration.

    python -m shared.deploy_defaults ur5     # prints "SAMPLERS ARMS SIDES" (read by deploy/collect.sh)
"""
import tomllib

from shared.config import REPO_ROOT

COLLECT_TOML = REPO_ROOT / "deploy" / "config" / "collect.toml"


def collect_layout() -> tuple[int, int]:
    """(sampler stacks per machine, arms per stack): the [layout] of deploy/config/collect.toml."""
    with open(COLLECT_TOML, "rb") as f:
        c = tomllib.load(f)["layout"]
    samplers, arms = c["samplers"], c["arms"]
    if not (isinstance(samplers, int) and isinstance(arms, int) and 1 <= samplers <= 64 and 1 <= arms <= 4096):
        raise ValueError(f"{COLLECT_TOML}: samplers must be in 1..64 and arms in 1..4096, got {samplers}, {arms}")
    return samplers, arms


def collect_sides(profile: str) -> int:
    """Rests per posture deploy/collect.sh asks for on a robot profile: two (the friction band's
    two ends) on an arm with joint friction, one on an arm without."""
    from shared.ur5.profiles import profile as profile_of
    return 2 if profile_of(profile).has_friction else 1


def main(argv: list[str] | None = None) -> None:
    """Print "SAMPLERS ARMS SIDES" for the robot profile argv[0] (default ur5)."""
    import sys
    argv = sys.argv[1:] if argv is None else argv
    print(*collect_layout(), collect_sides(argv[0] if argv else "ur5"))


if __name__ == "__main__":
    main()
