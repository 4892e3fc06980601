"""The process that formats ``truth.csv``, so the loop does not spend its time printing floats.

Formatting a row of ~45 numbers with ``%.9g`` costs the loop more than the ten
physics steps of a tick's autopilot update; :class:`sitl.loop.TruthLog` sends
the rows' raw doubles here in blocks instead, and this process (started with
``python -I -S``: standard library only, so it is up in a few milliseconds)
formats and appends them on another core.  The file's text is what the loop
would have written itself, byte for byte.

Protocol on stdin, one frame per block of rows (native byte order)::

    uint32 rows, uint32 text_bytes, rows * record_len float64, text

Each row is sent as a *record* of doubles, as the loop has them (the tick's
time, the vehicle's truth-number buffer, the crash flag, the inputs); ``text``
holds each row's string fields, already joined by commas, rows separated by
NUL.  Command line: ``PATH RECORD_LEN HEAD TAIL HEADER``, where ``HEAD`` and
``TAIL`` are comma-separated record indices: the row is the ``HEAD`` numbers, the
string fields, the ``TAIL`` numbers; ``HEADER`` is the first line of the file (the
column names).  Exit status 0 once stdin closes and every row is written; 3, after
one line on stderr giving the reason (``No space left on device``), when the file
cannot be written: the emulator then goes on without its truth log.
"""
import signal
import struct
import sys
from array import array

_FRAME = struct.Struct("=II")
#: exit status when the file cannot be written (the reason is the one line on stderr)
WRITE_FAILED = 3


def _read_exact(stream, n: int) -> bytes:
    data = stream.read(n)
    if len(data) != n:
        raise EOFError(f"truth log stream cut: {len(data)} of {n} bytes")
    return data


def main(argv) -> int:
    # the emulator decides when logging ends (it closes our stdin); a console's Ctrl-C reaches us
    # too where there are no process sessions (Windows)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    path, n = argv[0], int(argv[1])
    head_idx = [int(i) for i in argv[2].split(",")]
    tail_idx = [int(i) for i in argv[3].split(",")]
    head = ",".join(["%.9g"] * len(head_idx))
    tail = ",".join(["%.9g"] * len(tail_idx))
    stdin = sys.stdin.buffer
    try:
        return _copy(stdin, path, n, head_idx, tail_idx, head, tail, argv[4])
    except OSError as exc:           # the file, not the stream: a full disk, an I/O error
        print(exc.strerror or exc, file=sys.stderr)
        return WRITE_FAILED


def _copy(stdin, path, n, head_idx, tail_idx, head, tail, header) -> int:
    with open(path, "a", buffering=1 << 16) as fh:
        fh.write(header + "\n")
        fh.flush()                  # the header at once, as a reader of a running emulator expects it
        while True:
            hdr = stdin.read(_FRAME.size)
            if not hdr:
                return 0
            if len(hdr) != _FRAME.size:
                raise EOFError("truth log stream cut inside a frame header")
            rows, text_bytes = _FRAME.unpack(hdr)
            nums = array("d")
            nums.frombytes(_read_exact(stdin, 8 * n * rows))
            texts = _read_exact(stdin, text_bytes).decode("utf-8").split("\0")
            out = []
            for r in range(rows):
                rec = nums[r * n:(r + 1) * n]
                out.append(f"{head % tuple([rec[i] for i in head_idx])},{texts[r]},"
                           f"{tail % tuple([rec[i] for i in tail_idx])}\n")
            fh.write("".join(out))
            fh.flush()              # each block on disk as it comes: the file follows the flight, a full disk shows now


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
