"""The contract of the system and the code two or more of its processes share (docs/architecture.md)."""
import os

# Nothing here renders with MuJoCo (the recorder draws in Rerun): no GL back end. That also spares
# the probe process that `import mujoco` otherwise starts to find a glfw library.
os.environ.setdefault("MUJOCO_GL", "disable")
