"""Virtual human: pushes on the flange through the simulator's wrench input with force profiles."""
