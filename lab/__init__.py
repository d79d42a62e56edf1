"""Offline work: training, the results report, hand-guiding experiments, the process harness and
fixtures that tests and benchmarks share. Nothing here is a service; services never import lab/."""
import shared  # noqa: F401,E402  (its environment set-up comes first)
