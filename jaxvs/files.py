"""Files jaxvs writes and reads safely: atomic writes (a temp file in the
target folder, then ``os.replace``), JSON read with size, depth and number
caps, and the output-folder lock of the CLI's ``--out``.

[`jaxvs.io`][jaxvs.io] defines the file formats (gains, camera, mount,
versioned schemas); this module is how any of them reaches the disk.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path


#: What marks a temp file as jaxvs's own: every one is named
#: ``.NAME.jaxvs-<random>.tmp`` or ``.NAME.jaxvs-<random>.tmp.EXT`` (a video
#: keeps its extension: the encoder picks its container by it).
TEMP_MARK = ".jaxvs-"
#: The names `remove_stale_temp_files` removes: jaxvs's temp files only (a
#: user's ``.notes.tmp`` or ``.thesis.tmp.tex`` in an output folder is theirs).
TEMP_PATTERNS = (f".*{TEMP_MARK}*.tmp", f".*{TEMP_MARK}*.tmp.*")


def temp_file_beside(path, suffix: str = "") -> str:
    """A new, empty temp file next to ``path`` (its name in `TEMP_PATTERNS`),
    with the mode of a finished output (0666 less the umask); returns its path."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix="." + path.stem + TEMP_MARK, suffix=".tmp" + suffix)
    os.close(fd)
    os.chmod(tmp, _output_mode())
    return tmp


def _output_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask  # mkstemp makes 0600; outputs are for other programs to read


def atomic_write_bytes(path, data: bytes) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix="." + path.name + TEMP_MARK, suffix=".tmp")
    try:
        os.chmod(tmp, _output_mode())
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode())


def atomic_write_json(path, payload) -> Path:
    return atomic_write_text(path, json.dumps(payload, indent=2, allow_nan=False) + "\n")


def new_figure(nrows: int = 1, ncols: int = 1, *, figsize, **subplot_kw):
    """(figure, axes) like ``plt.subplots``, without pyplot: a
    ``matplotlib.figure.Figure`` that only ever writes files, so making one
    neither switches the user's backend (a notebook's inline figures stay)
    nor registers a window."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    return fig, fig.subplots(nrows, ncols, **subplot_kw)


def atomic_savefig(fig, path, **kwargs) -> Path:
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format=Path(path).suffix.lstrip(".") or "png", **kwargs)
    return atomic_write_bytes(path, buf.getvalue())


def atomic_savez(path, **arrays) -> Path:
    import io

    import numpy as np

    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return atomic_write_bytes(path, buf.getvalue())


def jsonable(x):
    """Plain JSON values: arrays to lists, NaN to None, +-inf to "inf" / "-inf"."""
    import math

    import numpy as np

    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (np.ndarray, np.generic)):
        return jsonable(x.tolist())
    if isinstance(x, float) and not math.isfinite(x):
        return None if math.isnan(x) else ("inf" if x > 0 else "-inf")
    return x


#: Caps on the JSON files jaxvs reads (gains files, tune configs): a file
#: written by hand or by another program gets a clear error, not a traceback.
MAX_JSON_BYTES = 16 * 2**20
MAX_JSON_DEPTH = 32
MAX_INT_DIGITS = 20
#: Largest magnitude of a number read from JSON (float32 holds 3.4e38;
#: products of gains must stay finite too).
MAX_JSON_NUMBER = 1e15
#: Largest gain magnitude a gains file may hold: products of gains and
#: errors stay finite in float32 (a lambda of 1e300 would be inf).
MAX_GAIN = 1e6


def read_schema_json(path, what: str, schema: str) -> dict:
    """`read_json`, then the top level must be an object whose ``"schema"``
    is ``schema``: a ValueError ``"invalid {what} {path}: ..."`` otherwise."""
    data = read_json(path, what)
    if not isinstance(data, dict):
        raise ValueError(f"invalid {what} {path}: top level must be an object")
    if data.get("schema") != schema:
        raise ValueError(f"invalid {what} {path}: schema must be {schema!r}, got {data.get('schema')!r}")
    return data


def read_json(path, what: str):
    """Parse the JSON file ``path`` with caps; every problem is a ValueError
    starting with ``what`` and the path (FileNotFoundError if missing).

    Refused: more than `MAX_JSON_BYTES`, nesting deeper than
    `MAX_JSON_DEPTH`, an integer of more than `MAX_INT_DIGITS`
    digits, a number of magnitude above `MAX_JSON_NUMBER` (or NaN /
    Infinity), bytes that are not UTF-8, an object with a key twice (JSON
    keeps the last silently: which one a writer meant is unknown)."""
    import math

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{what} not found: {path}")
    if not path.is_file():
        raise ValueError(f"{what} {path} is not a file")
    size = path.stat().st_size
    if size > MAX_JSON_BYTES:
        raise ValueError(f"{what} {path} is {size} bytes; at most {MAX_JSON_BYTES} are read")

    def fail(message):
        raise ValueError(f"{what} {path}: {message}")

    def parse_int(text):
        if len(text.lstrip("-")) > MAX_INT_DIGITS:
            fail(f"integer with {len(text.lstrip('-'))} digits (at most {MAX_INT_DIGITS})")
        return int(text)

    def parse_float(text):
        value = float(text)
        if not math.isfinite(value) or abs(value) > MAX_JSON_NUMBER:
            fail(f"number {text[:30]} is out of range (magnitude at most {MAX_JSON_NUMBER:g})")
        return value

    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        fail(f"not UTF-8 text ({exc.reason} at byte {exc.start})")
    except OSError as exc:
        fail(f"cannot be read ({exc.strerror or exc})")
    # Nesting depth from the brackets outside strings, before the parser
    # recurses into it.
    depth, deepest, in_str, escaped = 0, 0, False, False
    for ch in text:
        if in_str:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_str = False
        elif ch == '"':
            in_str = True
        elif ch in "[{":
            depth += 1
            if depth > deepest:
                deepest = depth
                if deepest > MAX_JSON_DEPTH:
                    fail(f"nested deeper than {MAX_JSON_DEPTH} levels")
        elif ch in "]}":
            depth -= 1
    def unique_keys(pairs):
        obj = {}
        for k, v in pairs:
            if k in obj:
                fail(f"the key {k!r} appears twice in one object")
            obj[k] = v
        return obj

    try:
        data = json.loads(text, parse_int=parse_int, parse_float=parse_float, object_pairs_hook=unique_keys,
                          parse_constant=lambda c: fail(f"non-finite number {c}"))
    except json.JSONDecodeError as exc:
        fail(f"not valid JSON ({exc})")
    except RecursionError:
        fail(f"nested deeper than {MAX_JSON_DEPTH} levels")
    _check_numbers(data, fail)
    return data


def _check_numbers(data, fail) -> None:
    """Integers (parse_int caps their digits) must also fit MAX_JSON_NUMBER."""
    stack = [("", data)]
    while stack:
        where, x = stack.pop()
        if isinstance(x, dict):
            stack.extend((f"{where}.{k}" if where else str(k), v) for k, v in x.items())
        elif isinstance(x, list):
            stack.extend((f"{where}[{i}]", v) for i, v in enumerate(x))
        elif isinstance(x, int) and not isinstance(x, bool) and abs(x) > MAX_JSON_NUMBER:
            fail(f"{where or 'value'}: number {x} is out of range (magnitude at most {MAX_JSON_NUMBER:g})")


LOCK_NAME = ".jaxvs.lock"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    except (OverflowError, ValueError):
        return False
    return True


def remove_stale_temp_files(folder) -> list:
    """Delete the temp files an interrupted write left in ``folder`` (the
    names of `TEMP_PATTERNS`: `atomic_write_bytes`, videos); call
    it under the folder's lock. Returns the removed paths."""
    removed = []
    for p in sorted({p for pattern in TEMP_PATTERNS for p in Path(folder).glob(pattern)}):
        try:
            p.unlink()
            removed.append(p)
        except OSError:
            pass
    return removed


class _Guard:
    """An OS lock (``flock``) on the folder itself around the check and
    take-over of its lock file: two processes that find the same stale lock
    cannot both take it (the one that unlinks second would remove the lock
    the first just made). The kernel drops it when its process dies, so the
    guard never goes stale, and it leaves no file behind."""

    def __init__(self, folder):
        self.path = Path(folder)
        self.fd = None

    def __enter__(self):
        try:
            import fcntl
        except ImportError:  # no flock (Windows): the O_EXCL lock alone
            return self
        self.fd = os.open(self.path, os.O_RDONLY)
        fcntl.flock(self.fd, fcntl.LOCK_EX)
        return self

    def __exit__(self, *exc):
        if self.fd is not None:
            import fcntl

            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = None
        return False


class OutputLock:
    """An exclusive lock on an output folder (``FOLDER/.jaxvs.lock`` holding
    the owner's pid): a second run on the same folder is refused with a
    ValueError naming the running process; a lock left by a process that no
    longer exists (killed) is taken over, by one process only (the check
    and the take-over run under `_Guard`). Entering also removes
    stale temp files of killed writes. Use as a context manager."""

    def __init__(self, folder, what: str = "jaxvs"):
        self.folder = Path(folder)
        self.path = self.folder / LOCK_NAME
        self.what = what
        self._held = False

    def __enter__(self):
        self.folder.mkdir(parents=True, exist_ok=True)
        with _Guard(self.folder):
            return self._take()

    def _take(self):
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                try:
                    text = self.path.read_text().split()
                    pid = int(text[0]) if text else -1
                except (OSError, ValueError):
                    pid = -1
                if pid > 0 and pid != os.getpid() and _pid_alive(pid):
                    raise ValueError(f"{self.folder} is in use by process {pid} ({' '.join(text[1:]) or 'jaxvs'}); "
                                     f"wait for it to finish or use another output folder")
                self.path.unlink(missing_ok=True)  # stale: its process is gone
                continue
            with os.fdopen(fd, "w") as f:
                f.write(f"{os.getpid()} {self.what}\n")
            self._held = True
            remove_stale_temp_files(self.folder)
            return self
        raise ValueError(f"cannot take the lock {self.path}")

    def __exit__(self, *exc):
        if self._held:
            self.path.unlink(missing_ok=True)
            self._held = False
        return False


def check_writable_folder(folder, flag: str = "--out") -> Path:
    """``folder`` as an output folder: created if missing; ValueError naming
    ``flag`` if it is a file or cannot be written."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"{flag}: {folder} is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".write-test" + TEMP_MARK, suffix=".tmp")
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise ValueError(f"{flag}: cannot write to {folder} ({exc.strerror or exc})") from None
    return folder


def check_writable_file(path, flag: str = "--out") -> Path:
    """``path`` as an output file: ValueError naming ``flag`` if it is a
    folder or its folder cannot be written."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{flag}: {path} is a folder; give a file name")
    check_writable_folder(path.parent if str(path.parent) else Path("."), flag)
    return path
