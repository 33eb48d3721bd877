"""Test-wide setup: headless rendering, whichever test module imports mujoco first."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
