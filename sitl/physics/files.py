"""Reading input files within limits: the parameter, vehicle, propeller, motor, airfoil and campaign
files are a few kB, so a device, a FIFO or a mistaken multi-GB file is refused, not read.

Standard library only: the command-line helpers (:mod:`sitl.cli`) and the ground-station scripts
use it without the numerical stack.
"""
from __future__ import annotations

import os
import stat
from pathlib import Path

__all__ = ["MAX_INPUT_BYTES", "InputError", "file_problem", "read_limited"]


#: largest input file read (vehicle, propeller, motor, airfoil, parameter and campaign files are a
#: few kB): a device such as /dev/zero or a mistaken multi-GB file is refused, not read
MAX_INPUT_BYTES = 1_000_000


class InputError(ValueError):
    """Bad input (an option or a file): one line, exit status 2 in the command-line tools.

    The message names the option, or the file and its key, and what was expected.
    :class:`ParamError` is one; :mod:`sitl.cli` uses it for options.
    """


def file_problem(p: Path, max_bytes: int = MAX_INPUT_BYTES) -> str | None:
    """Why ``p`` cannot be read as an input file (None: it can)."""
    try:
        st = p.stat()
    except FileNotFoundError:
        return "no such file"
    except (OSError, ValueError) as exc:
        return getattr(exc, "strerror", None) or str(exc)
    if not stat.S_ISREG(st.st_mode):
        return "not a regular file"
    if st.st_size > max_bytes:
        return f"{st.st_size} bytes, more than the {max_bytes} bytes an input file may have"
    return None


def read_limited(path, max_bytes: int = MAX_INPUT_BYTES) -> bytes:
    """The bytes of a regular file of at most ``max_bytes``.

    Raises
    ------
    InputError
        The reason alone (the caller names the file): no such file, not a regular file (a device,
        a FIFO, a folder), too large, unreadable.
    """
    p = Path(path)
    if "\x00" in str(p):
        raise InputError("a file name cannot contain a NUL character")
    try:
        with open(p, "rb") as fh:
            st = os.fstat(fh.fileno())
            if not stat.S_ISREG(st.st_mode):
                raise InputError("not a regular file")
            data = fh.read(max_bytes + 1)
    except FileNotFoundError:
        raise InputError("no such file") from None
    except IsADirectoryError:
        raise InputError("a folder, not a file") from None
    except OSError as exc:
        raise InputError(exc.strerror or str(exc)) from None
    if len(data) > max_bytes:
        raise InputError(f"larger than the {max_bytes} bytes an input file may have")
    return data
