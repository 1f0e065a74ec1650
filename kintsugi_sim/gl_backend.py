"""Pick MuJoCo's OpenGL backend before MuJoCo is imported.

MuJoCo reads ``MUJOCO_GL`` when its rendering module loads and defaults to GLFW, which needs a display: on
a headless machine (every CI box) the first render dies in a long GLFW traceback.  With ``MUJOCO_GL`` unset
and no display, :func:`choose_gl_backend` picks EGL when libEGL loads, else OSMesa when libOSMesa loads,
and otherwise raises :class:`GlBackendError` saying what to install and set.  A ``MUJOCO_GL`` the user set
is kept as it is.  The rendering commands apply the choice first, through
:func:`kintsugi_sim.commands._gl_backend.ensure_gl_backend`, which stops with that message in one line.
"""

from __future__ import annotations

import ctypes
import os
from collections.abc import Mapping, Sequence

__all__ = ["GL_LIBRARIES", "GlBackendError", "choose_gl_backend"]

#: Shared libraries that make a headless backend usable, tried in this order (EGL first: it is faster).
GL_LIBRARIES: dict[str, tuple[str, ...]] = {
    "egl": ("libEGL.so.1", "libEGL.so"),
    "osmesa": ("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so"),
}

#: What to install for each backend (Debian / Ubuntu package names, as in the README).
_PACKAGES = {"egl": "libegl1 libegl-mesa0 libgl1-mesa-dri", "osmesa": "libosmesa6"}


class GlBackendError(RuntimeError):
    """No display and no loadable headless OpenGL library; the message says what to install and set."""


def _loads(names: Sequence[str]) -> bool:
    for name in names:
        try:
            ctypes.CDLL(name)
        except OSError:
            continue
        return True
    return False


def choose_gl_backend(environ: Mapping[str, str] | None = None,
                      libraries: Mapping[str, Sequence[str]] | None = None) -> str | None:
    """The ``MUJOCO_GL`` value to use, or None to leave MuJoCo's default (a display is there).

    Parameters
    ----------
    environ : mapping, optional
        The environment to read (default: ``os.environ``).
    libraries : mapping, optional
        Backend → candidate shared-library names (default: :data:`GL_LIBRARIES`).

    Returns
    -------
    str or None
        ``environ["MUJOCO_GL"]`` when set; None when ``DISPLAY`` or ``WAYLAND_DISPLAY`` is set; else
        ``"egl"`` or ``"osmesa"``, the first whose library loads (``PYOPENGL_PLATFORM``, when set to one
        of them, is preferred, because MuJoCo refuses a different pair).

    Raises
    ------
    GlBackendError
        Headless and neither library loads.
    """
    environ = os.environ if environ is None else environ
    libraries = GL_LIBRARIES if libraries is None else libraries
    if environ.get("MUJOCO_GL"):
        return environ["MUJOCO_GL"]
    if environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"):
        return None
    order = list(libraries)
    preferred = environ.get("PYOPENGL_PLATFORM", "").lower()
    if preferred in libraries:
        order.remove(preferred)
        order.insert(0, preferred)
    for backend in order:
        if _loads(libraries[backend]):
            return backend
    raise GlBackendError(
        "no display and no headless OpenGL library (" + ", ".join(n for b in order for n in libraries[b][:1])
        + " not found): install " + " or ".join(_PACKAGES.get(b, b) for b in order)
        + ", or set MUJOCO_GL=egl|osmesa|glfw for the backend you have")

