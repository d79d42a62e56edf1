"""Helpers shared by the fast tier's tests of the interaction core."""
import pytest


def _decided(tick, max_ticks: int = 100):
    """Tick until the error that appeared is decided (absorbed or followed); nothing moves before.
    Returns (ticks taken, that tick's result)."""
    for n in range(1, max_ticks + 1):
        r = tick()
        if r.absorbed[0] or r.changed:
            return n, r
    raise AssertionError(f"undecided after {max_ticks} ticks")


@pytest.fixture
def decided():
    """decided(tick) -> (ticks, result): see _decided."""
    return _decided
