"""Unmodelled attachments: named simulator scenarios (SimConfig.scenario / --scenario).

Each scenario is an ``shared.ur5.mjcf.Attachment`` subclass registered in SCENARIOS by name; the
simulator mounts it on every arm. The learned model sees its effect in the data; the nominal
analytic model (shared/ur5/dh.py) knows nothing of it.
"""
from shared.ur5.mjcf import NO_ATTACHMENT, Attachment

SCENARIOS: dict[str, type[Attachment]] = {}


def register(cls: type[Attachment]) -> type[Attachment]:
    SCENARIOS[cls.name] = cls
    return cls


def attachment_for(name: str) -> Attachment:
    """The attachment of a scenario name ("" or "none": nothing attached)."""
    if name in ("", "none"):
        return NO_ATTACHMENT
    try:
        return SCENARIOS[name]()
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; known: {sorted(SCENARIOS)}") from None
