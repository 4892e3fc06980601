"""One switch for compiled kernels.

Every physics kernel is written once, in plain Python on floats and numpy
arrays, and decorated with :func:`njit`.  With numba installed the kernels are
compiled (and cached on disk, so a second run starts fast); setting the
environment variable ``SITL_NO_JIT=1`` runs the very same source as plain
Python, which is what coverage tools and debuggers want.
"""
import hashlib
import os
from pathlib import Path

_DISABLED = os.environ.get("SITL_NO_JIT", "") not in ("", "0")


def _source_cache_dir() -> str:
    """A numba cache directory keyed by the content of the kernel modules of ``sitl/`` and ``autopilot/``.

    Numba revalidates a cached kernel against its own source file only: a kernel that inlines or
    calls kernels of other modules (the plant in ``autopilot/design/trim.py``, say) would otherwise keep
    a stale compiled copy after those modules change - and read new parameter layouts at old
    offsets, silently.  Keying the whole cache by every module that has kernels makes any change
    to one of them recompile them all.
    ``NUMBA_CACHE_DIR``, when set, is honoured as given.
    """
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for pkg in ("sitl", "autopilot"):
        for f in sorted((root / pkg).rglob("*.py")):
            text = f.read_bytes()
            if b"njit" in text:          # only modules with kernels: other edits need no recompile
                h.update(f.relative_to(root).as_posix().encode())
                h.update(text)
    base = Path(os.environ.get("HYBRID_SITL_CACHE", Path.home() / ".cache" / "hybrid-vtol-sitl"))
    return str(base / f"numba-{h.hexdigest()[:16]}")

try:  # pragma: no cover - exercised implicitly
    if _DISABLED:
        raise ImportError
    import numba as _numba

    if not os.environ.get("NUMBA_CACHE_DIR"):
        _numba.config.CACHE_DIR = _source_cache_dir()

    def njit(fn=None, *, borrow=False, **kw):
        """Compile ``fn`` with numba in nopython mode, cached, IEEE-exact maths.

        ``borrow=True`` is for kernels that neither allocate nor return arrays: they are compiled
        without numba's reference counting (numba's ``_nrt=False``), so their array arguments and
        views are borrowed from the caller, which keeps them alive.  Otherwise every call pays an
        atomic increment and decrement per array argument, which in the plant (23 arrays, four
        evaluations per step) cost more than a third of the step.  An allocation in such a kernel
        fails at compile time.
        """
        opts = dict(cache=True, nogil=True, fastmath=False)
        if borrow:
            opts["_nrt"] = False
        opts.update(kw)
        if fn is None:
            return lambda f: _numba.njit(**opts)(f)
        return _numba.njit(**opts)(fn)

    JIT_ENABLED = True
except ImportError:  # pragma: no cover
    def njit(fn=None, *, borrow=False, **kw):
        """No-op decorator used when numba is absent or disabled."""
        if fn is None:
            return lambda f: f
        return fn

    JIT_ENABLED = False


def kernel_cache_is_warm() -> bool:
    """Whether the compiled kernels of this source are on disk (False: the next start compiles them,
    which takes a minute or two).  True without numba: nothing to compile."""
    if not JIT_ENABLED:
        return True
    d = Path(_numba.config.CACHE_DIR)
    return d.is_dir() and any(d.rglob("*.nbi"))
