"""The processes of the running system; each imports shared/ only (docs/architecture.md)."""
import shared  # noqa: F401  (its environment set-up comes before any service module)
