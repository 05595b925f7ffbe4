"""Headless OpenGL through EGL: library check and per-process context creation.

A GL context does not survive ``fork``: :func:`context` creates one lazily in the process that first renders.
Workers started with ``spawn``/``forkserver`` (or forked before the parent rendered) each make their own; a
child forked after its parent rendered gets a clear error instead of a Mesa deadlock.
"""

from __future__ import annotations

import ctypes.util
import os
import sys
import threading

INSTALL_LINE = "sudo apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri"


class GLUnavailableError(RuntimeError):
    """The system EGL/OpenGL libraries are missing or no EGL context can be made."""


def missing_libraries() -> list[str]:
    """Names of the system GL libraries that the dynamic loader cannot find."""
    missing = []
    if ctypes.util.find_library("EGL") is None:
        missing.append("libEGL (libegl1)")
    if ctypes.util.find_library("GL") is None and ctypes.util.find_library("OpenGL") is None:
        missing.append("libGL (libgl1)")
    dri_dirs = ["/usr/lib/x86_64-linux-gnu/dri", "/usr/lib/aarch64-linux-gnu/dri", "/usr/lib/dri", "/usr/lib64/dri"]
    nvidia = ctypes.util.find_library("EGL_nvidia") is not None
    if not nvidia and not any(os.path.exists(os.path.join(d, "swrast_dri.so")) for d in dri_dirs):
        if ctypes.util.find_library("EGL_mesa") is None:
            missing.append("Mesa EGL (libegl-mesa0)")
        missing.append("Mesa DRI drivers (libgl1-mesa-dri)")
    return missing


def require_gl() -> None:
    """Raise GLUnavailableError with the install line when the GL libraries are missing."""
    missing = missing_libraries()
    if missing:
        raise GLUnavailableError(
            f"ProcRoom renders with OpenGL through EGL, but {', '.join(missing)} could not be found. "
            f"Install them with: {INSTALL_LINE}"
        )


_LOCAL = threading.local()
"""One context per thread: an EGL context is current in one thread only, so a thread that renders (e.g. the RL
collector thread stepping in-process envs) gets its own."""
_CONTEXT_PID: int | None = None


def _load_triton_first() -> None:
    """Import triton (if installed) before Mesa: both bring their own LLVM, and loading triton's after
    llvmpipe's segfaults the process (torch imports triton lazily, e.g. from Lightning or torch.compile)."""
    import importlib.util

    if importlib.util.find_spec("triton") is not None:
        try:
            import triton.runtime  # noqa: F401
        except Exception:  # a broken triton install is torch's problem, not the renderer's
            pass


def context():
    """This thread's moderngl EGL context in this process (created on first use; an error after a fork)."""
    global _CONTEXT_PID
    ctx = getattr(_LOCAL, "context", None)
    if ctx is not None and _CONTEXT_PID == os.getpid():
        return ctx
    if _CONTEXT_PID is not None and _CONTEXT_PID != os.getpid():
        # Mesa's EGL state and llvmpipe's threads do not survive fork(): a new context would deadlock.
        raise GLUnavailableError(
            "this process was forked from one that had already created an OpenGL context, and Mesa cannot be "
            "used after fork. Start worker processes with the 'spawn' or 'forkserver' method, e.g. "
            "gymnasium.vector.AsyncVectorEnv(fns, context='forkserver'), or create envs before rendering in the parent"
        )
    require_gl()
    _load_triton_first()
    import moderngl

    try:
        ctx = moderngl.create_standalone_context(backend="egl", require=330)
    except Exception as exc:
        raise GLUnavailableError(
            f"could not create an EGL OpenGL 3.3 context ({exc}). On a headless machine install {INSTALL_LINE}; "
            "on NVIDIA make sure the driver's EGL library (libEGL_nvidia) is visible"
        ) from exc
    _LOCAL.context, _CONTEXT_PID = ctx, os.getpid()
    return ctx


def context_created() -> bool:
    """Whether this process (or the parent it was forked from) has created a GL context."""
    return _CONTEXT_PID is not None


def renderer_name() -> str:
    return context().info["GL_RENDERER"]


def main() -> int:
    try:
        require_gl()
        name = renderer_name()
    except GLUnavailableError as exc:
        print(f"mvfm: {exc}", file=sys.stderr)
        return 1
    print(f"OpenGL via EGL: {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
