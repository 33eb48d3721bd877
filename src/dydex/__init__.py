"""dydex: dynamic dexterous bimanual handover with multi-agent RL from one head-mounted RGB camera."""

import os

# Headless rendering by default: MuJoCo picks its GL backend when it is first imported, and
# without a display GLFW (its default) fails. EGL through Mesa works on a bare machine; set
# MUJOCO_GL=osmesa (or glfw with a display) before importing dydex to choose another.
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
