"""Headless offscreen rendering of a MuJoCo model, one GL context per renderer.

Why not Gymnasium's ``MujocoRenderer``: it does not make its context current before rendering, so
several environments rendering in one process corrupt each other's frames (Meta-World issue 448),
and it always renders into the model's 640x480 multisampled buffer. This renderer is built on
MuJoCo's own low-level API (``MjrContext``, ``mjv_updateScene``, ``mjr_render``), creates its GL
context lazily in the process that renders (so ``AsyncVectorEnv`` workers each get their own),
makes it current before every frame, and frees it on ``close()`` or at interpreter exit.

Backend: ``MUJOCO_GL`` when set (``egl``, ``osmesa`` or ``glfw``); otherwise ``glfw`` when a
display is present, else EGL, falling back to OSMesa. The headless choice is probed once, in a
subprocess (PyOpenGL binds its platform at first import, so a failed EGL attempt in this process
would rule out OSMesa), and written back to ``MUJOCO_GL`` so that child processes inherit it.
"""

from __future__ import annotations

import atexit
import importlib
import os
import subprocess
import sys
import weakref
from dataclasses import dataclass

import mujoco
import numpy as np

QUALITIES = ("fast", "standard")
BACKENDS = ("egl", "osmesa", "glfw")
DEBIAN_PACKAGES = "libegl1 libgl1-mesa-dri libosmesa6"

_PROBE = """
import mujoco
from mujoco.{backend} import GLContext
ctx = GLContext(16, 16)
ctx.make_current()
model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
con.free()
ctx.free()
"""

_backend: str | None = None
_probe_errors: dict[str, str] = {}


class RenderingUnavailableError(RuntimeError):
    """No OpenGL backend can render here."""


def probe_backend(backend: str, timeout: float = 60.0) -> str | None:
    """Try to render with ``backend`` in a fresh interpreter; ``None`` if it works, else the error."""
    env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
    try:
        proc = subprocess.run(
            [sys.executable, "-c", _PROBE.format(backend=backend)],
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout,
        )
    except subprocess.TimeoutExpired:
        return f"timed out after {timeout:.0f}s"
    if proc.returncode == 0:
        return None
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    return lines[-1] if lines else f"exit code {proc.returncode}"


def gl_backend() -> str:
    """The OpenGL backend this process renders with, chosen (and probed if need be) once."""
    global _backend
    if _backend is not None:
        return _backend
    requested = os.environ.get("MUJOCO_GL", "").strip().lower()
    if requested:
        if requested not in BACKENDS:
            raise RenderingUnavailableError(
                f"MUJOCO_GL={requested!r} is not supported by compenv; allowed: {', '.join(BACKENDS)}"
            )
        _backend = requested
        return _backend
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        _backend = "glfw"
        return _backend
    for candidate in ("egl", "osmesa"):
        error = probe_backend(candidate)
        if error is None:
            _backend = candidate
            os.environ["MUJOCO_GL"] = candidate
            return _backend
        _probe_errors[candidate] = error
    detail = "; ".join(f"{b}: {e}" for b, e in _probe_errors.items())
    raise RenderingUnavailableError(
        "no headless OpenGL backend works here, so pixel observations cannot be rendered "
        f"({detail}). On Debian/Ubuntu install: apt-get install {DEBIAN_PACKAGES} "
        "(or use obs_mode='state', which renders nothing)."
    )


def _context_class(backend: str):
    if backend == "egl":
        os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    elif backend == "osmesa":
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    try:
        return importlib.import_module(f"mujoco.{backend}").GLContext
    except Exception as err:  # ImportError, or PyOpenGL bound to another platform
        raise RenderingUnavailableError(
            f"cannot load the {backend!r} OpenGL backend ({err}). On Debian/Ubuntu install: "
            f"apt-get install {DEBIAN_PACKAGES}; or choose another with MUJOCO_GL=egl|osmesa."
        ) from err


_live: weakref.WeakSet[Renderer] = weakref.WeakSet()
_atexit_registered = False


def _close_all() -> None:
    for renderer in list(_live):
        renderer.close()


@dataclass(frozen=True)
class CameraView:
    """Where a frame is taken from, and how it is turned upright."""

    camera_id: int
    rotate_180: bool


class Renderer:
    """Renders RGB frames of one ``MjModel``/``MjData`` pair from named cameras.

    ``quality="standard"`` keeps the model's own visual settings (Meta-World's look: shadows,
    reflections, 4x multisampling in a 640x480 buffer). ``quality="fast"`` turns off shadows,
    reflections and multisampling and shrinks the offscreen buffer to ``max_size``: several times
    faster under software OpenGL, at the cost of those effects.
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, quality: str, max_size: tuple[int, int]):
        if quality not in QUALITIES:
            raise ValueError(f"unknown render quality {quality!r}; allowed: {', '.join(QUALITIES)}")
        self.model, self.data, self.quality = model, data, quality
        self.max_width, self.max_height = int(max_size[0]), int(max_size[1])
        self._gl = None
        self._con = None
        self._scene = None
        self._option = mujoco.MjvOption()
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._views: dict[str, CameraView] = {}
        self._pid: int | None = None

    def view(self, camera: str) -> CameraView:
        """The camera's id, and whether its frames need a 180-degree turn to be upright.

        A fixed camera whose image "up" axis points below the horizon (as Meta-World's corner
        cameras do) renders upside down; turning it by 180 degrees makes world-up image-up without
        mirroring. Tracking cameras are left as MuJoCo renders them.
        """
        if camera not in self._views:
            cam_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
            if cam_id < 0:
                raise ValueError(f"unknown camera {camera!r}")
            mujoco.mj_kinematics(self.model, self.data)
            up_z = self.data.cam_xmat[cam_id].reshape(3, 3)[2, 1]
            fixed = self.model.cam_mode[cam_id] == mujoco.mjtCamLight.mjCAMLIGHT_FIXED
            self._views[camera] = CameraView(cam_id, bool(fixed and up_z < 0))
        return self._views[camera]

    def _ensure_context(self) -> None:
        if self._con is not None and self._pid == os.getpid():
            return
        global _atexit_registered
        backend = gl_backend()
        gl_class = _context_class(backend)
        vis = self.model.vis
        if self.quality == "fast":
            vis.quality.offsamples = 0
            vis.quality.shadowsize = 0
            vis.global_.offwidth = self.max_width
            vis.global_.offheight = self.max_height
        else:
            vis.global_.offwidth = max(vis.global_.offwidth, self.max_width)
            vis.global_.offheight = max(vis.global_.offheight, self.max_height)
        try:
            self._gl = gl_class(vis.global_.offwidth, vis.global_.offheight)
            self._gl.make_current()
            self._con = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_150)
        except Exception as err:
            self._gl = self._con = None
            raise RenderingUnavailableError(
                f"cannot create an OpenGL context with MUJOCO_GL={backend} ({err}). On Debian/Ubuntu "
                f"install: apt-get install {DEBIAN_PACKAGES}; or set MUJOCO_GL to another backend."
            ) from err
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._scene = mujoco.MjvScene(self.model, maxgeom=10_000)
        if self.quality == "fast":
            self._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            self._scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self._pid = os.getpid()
        _live.add(self)
        if not _atexit_registered:
            # registered after the first context exists, so it runs before mujoco.egl's
            # eglTerminate (atexit is last-in first-out): no EGL noise at interpreter exit
            atexit.register(_close_all)
            _atexit_registered = True

    def render(self, camera: str, width: int, height: int) -> np.ndarray:
        """An upright ``(height, width, 3)`` uint8 frame of the current state."""
        if width > self.max_width or height > self.max_height:
            raise ValueError(f"frame {width}x{height} exceeds this renderer's {self.max_width}x{self.max_height}")
        view = self.view(camera)
        self._ensure_context()
        self._gl.make_current()
        self._camera.fixedcamid = view.camera_id  # a model camera, fixed or tracking
        mujoco.mjv_updateScene(
            self.model, self.data, self._option, None, self._camera, mujoco.mjtCatBit.mjCAT_ALL, self._scene
        )
        rect = mujoco.MjrRect(0, 0, width, height)
        mujoco.mjr_render(rect, self._scene, self._con)
        frame = np.empty((height, width, 3), dtype=np.uint8)
        mujoco.mjr_readPixels(frame, None, rect, self._con)
        # OpenGL rows run bottom-up: a vertical flip is the plain upright image, and a
        # horizontal flip on top of it is the 180-degree turn upside-down cameras need
        return np.ascontiguousarray(frame[:, ::-1] if view.rotate_180 else frame[::-1])

    def close(self) -> None:
        """Free the GL resources; safe to call more than once."""
        if self._con is not None and self._pid == os.getpid():
            try:
                self._gl.make_current()
                self._con.free()
                self._gl.free()
            except Exception:  # noqa: BLE001 - best effort at teardown
                pass
        self._con = self._gl = self._scene = None
        _live.discard(self)
