"""The rendering commands' OpenGL step: set ``MUJOCO_GL`` before MuJoCo is imported, or stop in one line.

The choice itself (display, user setting, which headless library loads) is
:func:`kintsugi_sim.gl_backend.choose_gl_backend`; this module turns its failure into the commands' one
``error:`` line.
"""

from __future__ import annotations

import os

from kintsugi_sim.commands._cli_errors import fail
from kintsugi_sim.gl_backend import GlBackendError, choose_gl_backend

__all__ = ["ensure_gl_backend"]


def ensure_gl_backend(command: str = "this command") -> str | None:
    """Set ``MUJOCO_GL`` in ``os.environ`` from :func:`~kintsugi_sim.gl_backend.choose_gl_backend`; one
    ``error:`` line if none works.

    Call it before anything imports MuJoCo's renderer; worker processes inherit the variable.

    Parameters
    ----------
    command : str, optional
        The command named in the error line (e.g. ``"kintsugi policy eval"``).

    Returns
    -------
    str or None
        The backend set (or already set), None when a display is there.
    """
    try:
        backend = choose_gl_backend()
    except GlBackendError as err:
        fail(f"{command} renders camera views, but {err}")
    if backend is not None:
        os.environ["MUJOCO_GL"] = backend
    return backend
