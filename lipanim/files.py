"""File I/O at the edge: atomic writes (SPEC §6) and JSON reading with clear errors."""

import json
import os
import tempfile
from pathlib import Path

from lipanim.errors import in_file


def write_atomic(path: str | os.PathLike, data) -> Path:
    """Write ``data`` to ``path`` atomically: a temporary file in the same folder, then rename.

    ``data``: bytes, str (UTF-8), or a function that writes the file at the temporary path it
    is given (which keeps the extension of ``path``, for writers that go by it, like USD's).
    A failed or interrupted write leaves no partial file and never damages an existing one.
    """
    path = Path(path)
    if isinstance(data, str):
        data = data.encode("utf-8")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise in_file(path, f"output folder {folder} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix or ".tmp",
                               dir=folder)
    try:
        with os.fdopen(fd, "wb") as f:
            if not callable(data):
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
        if callable(data):
            data(Path(tmp))
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_json(path: str | os.PathLike):
    """Parse a JSON file; any failure becomes an InputError naming the file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise in_file(path, "no such file") from None
    except IsADirectoryError:
        raise in_file(path, "is a folder, not a file") from None
    except UnicodeDecodeError:
        raise in_file(path, "not a JSON file (not UTF-8 text)") from None
    except OSError as e:
        raise in_file(path, f"cannot read ({e.strerror})") from None
    try:
        return json.loads(text, parse_constant=_reject_constant)
    except ValueError as e:
        raise in_file(path, f"not valid JSON ({e})") from None


def _reject_constant(name: str):
    raise ValueError(f"{name} is not a number JSON allows")


def dumps_json(obj) -> str:
    """Compact JSON with exact float round-trip (repr), refusing NaN/inf."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False) + "\n"
