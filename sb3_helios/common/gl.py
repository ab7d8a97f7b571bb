"""Which OpenGL backend MuJoCo renders with where no display exists (imported by the package before MuJoCo).

MuJoCo picks its GL library from ``MUJOCO_GL`` (and PyOpenGL from ``PYOPENGL_PLATFORM``) when it
is first imported, and Gymnasium's renderer reads ``MUJOCO_GL`` again when it makes a context.
Without a display and without a user's choice, :func:`select_gl_backend` sets both to the first
headless backend whose library is installed: EGL (Mesa's llvmpipe on a CPU, a GPU driver's EGL
where one exists), else OSMesa. It only looks for files; :func:`find_gl_backend` is the real
test: it renders a frame in a child process, since a failed GL start can abort a process.

It imports only the standard library: ``sb3_helios.common`` runs :func:`select_gl_backend` when
imported, before anything of the package imports MuJoCo.
"""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
from collections.abc import MutableMapping, Sequence
from pathlib import Path

#: Headless backends in the order they are tried (EGL rendered as fast as OSMesa on llvmpipe, and
#: uses a GPU where one exists; Mesa 25.1 dropped OSMesa).
GL_BACKENDS: tuple[str, ...] = ("egl", "osmesa")
#: The Debian packages that give each backend on a CPU.
GL_APT_PACKAGES: dict[str, str] = {"egl": "libegl1 libgl1-mesa-dri", "osmesa": "libosmesa6"}
#: The shared libraries each backend loads (any one of them will do; EGL needs a vendor library too).
_GL_LIBRARIES: dict[str, tuple[str, ...]] = {"egl": ("libEGL.so.1",), "osmesa": ("libOSMesa.so.8", "libOSMesa.so.6")}
_EGL_VENDORS: tuple[str, ...] = ("libEGL_mesa.so.0", "libEGL_nvidia.so.0")
#: The MUJOCO_GL that :func:`select_gl_backend` set in this process (None: it set none; any other value is a user's).
AUTO_SELECTED: str | None = None


def needs_headless_gl(environ: MutableMapping[str, str] | None = None) -> bool:
    """Whether this is Linux without a display (elsewhere MuJoCo's default, GLFW, is left to work)."""
    environ = os.environ if environ is None else environ
    return sys.platform == "linux" and not (environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"))


def _library_dirs() -> list[Path]:
    """Where the dynamic linker looks on common Linux layouts (LD_LIBRARY_PATH first)."""
    extra = [Path(p) for p in os.environ.get("LD_LIBRARY_PATH", "").split(os.pathsep) if p]
    arch = sysconfig.get_config_var("MULTIARCH") or ""
    roots = ["/usr/lib", "/lib", "/usr/local/lib", "/usr/lib64", "/lib64", str(Path(sys.prefix) / "lib")]
    arch_dirs = [Path(root) / arch for root in roots[:3] if arch]
    return [*extra, *arch_dirs, *(Path(root) for root in roots)]


def _installed(names: Sequence[str]) -> bool:
    """Whether one of the shared libraries ``names`` is in a library directory."""
    return any((folder / name).exists() for folder in _library_dirs() for name in names)


def gl_library_installed(backend: str) -> bool:
    """Whether ``backend``'s libraries are on this machine (files only: nothing is loaded)."""
    if backend not in _GL_LIBRARIES or not _installed(_GL_LIBRARIES[backend]):
        return False
    return backend != "egl" or _installed(_EGL_VENDORS)


def select_gl_backend(environ: MutableMapping[str, str] | None = None) -> str | None:
    """Set MUJOCO_GL (and PYOPENGL_PLATFORM) to an installed headless backend where no display and no user choice exist.

    A PYOPENGL_PLATFORM the user set names the only candidate (the two must agree). Returns the
    backend set, or None where nothing was changed.
    """
    global AUTO_SELECTED
    environ = os.environ if environ is None else environ
    if environ.get("MUJOCO_GL") or not needs_headless_gl(environ):
        return None
    platform = environ.get("PYOPENGL_PLATFORM")
    for backend in GL_BACKENDS if not platform else tuple(b for b in GL_BACKENDS if b == platform):
        if gl_library_installed(backend):
            environ["MUJOCO_GL"] = backend
            environ.setdefault("PYOPENGL_PLATFORM", backend)
            if environ is os.environ:
                AUTO_SELECTED = backend
            return backend
    return None


def backends_to_try() -> tuple[str, ...]:
    """The user's MUJOCO_GL alone when they set one, else the headless backends (the installed ones first)."""
    current = os.environ.get("MUJOCO_GL")
    if current and current != AUTO_SELECTED:
        return (current,)
    return tuple(sorted(GL_BACKENDS, key=lambda b: (b != current, not gl_library_installed(b))))


def no_backend_message(tried: Sequence[str]) -> str:
    """The one-line error for no working backend: what was tried and the Debian package to install."""
    known = [b for b in tried if b in GL_APT_PACKAGES] or list(GL_BACKENDS)
    install = " or ".join(f"`apt-get install {GL_APT_PACKAGES[b]}` (MUJOCO_GL={b})" for b in known)
    tried_text = ", ".join(f"MUJOCO_GL={b}" for b in tried)
    return f"no GL backend renders here (tried {tried_text}): install one, {install}, or run where a display or GPU exists"


_GL_PROBE = """
import mujoco
xml = "<mujoco><worldbody><light pos='0 0 1'/><geom type='sphere' size='.1' rgba='1 0 0 1'/></worldbody></mujoco>"
model = mujoco.MjModel.from_xml_string(xml)
renderer = mujoco.Renderer(model, 16, 16)
try:
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    renderer.update_scene(data)
    frame = renderer.render()
finally:
    renderer.close()
assert frame.shape == (16, 16, 3) and frame.any(), "a blank frame"
"""


def probe_gl_backend(backend: str, timeout_s: float = 60.0) -> bool:
    """Whether MuJoCo renders a small frame with ``backend`` (in a child process)."""
    env = dict(os.environ, MUJOCO_GL=backend)
    if backend in GL_BACKENDS:
        env["PYOPENGL_PLATFORM"] = backend
    try:
        proc = subprocess.run([sys.executable, "-c", _GL_PROBE], env=env, capture_output=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return False
    return proc.returncode == 0


def use_gl_backend(backend: str) -> None:
    """Make this process render with ``backend`` (before its first GL context)."""
    global AUTO_SELECTED
    if os.environ.get("MUJOCO_GL") in (None, "", AUTO_SELECTED):
        AUTO_SELECTED = backend  # still this package's choice, not a user's
    os.environ["MUJOCO_GL"] = backend
    if backend in GL_BACKENDS:
        os.environ["PYOPENGL_PLATFORM"] = backend


#: Backends that rendered in a probe of this process (probed once: a child process costs seconds).
_RENDERED: set[str] = set()


def find_gl_backend(timeout_s: float = 60.0) -> str:
    """The first backend of :func:`backends_to_try` that renders; raises a one-line HeliosError naming the package to install."""
    tried = backends_to_try()
    for backend in tried:
        if backend in _RENDERED or probe_gl_backend(backend, timeout_s):
            _RENDERED.add(backend)
            return backend
    from sb3_helios.common.errors import HeliosError

    raise HeliosError(no_backend_message(tried))
