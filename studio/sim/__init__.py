"""The simulated robot: a room with three hinged stations, a Fetch robot, its head camera, and the patrol.

MuJoCo picks its OpenGL backend when it is first imported, and this package only ever renders offscreen, so the
headless EGL backend is made the default here, before any submodule imports mujoco. A value the user set wins.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
