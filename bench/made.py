"""Sessions that benchmarks make once in bench/out and keep: made again when the settings or
the generator's code (the modules ``lipanim synth`` renders with) change."""

import hashlib
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "lipanim"
GENERATOR = ("capture", "render", "synth", "video", "face", "deform")  # modules it renders with
KEY_FILE = "bench_key.txt"  # in the session folder: the digest it was made from


def generator_digest(*parts: bytes) -> str:
    """sha256 hex of ``parts`` (the settings, the motion) and the generator's source."""
    digest = hashlib.sha256()
    for part in parts:
        digest.update(part)
    for module in GENERATOR:
        digest.update((PACKAGE / f"{module}.py").read_bytes())
    return digest.hexdigest()


def is_current(folder: Path, key: str) -> bool:
    """Whether ``folder`` holds a session made from ``key`` (:func:`generator_digest`)."""
    stored = folder / KEY_FILE
    return ((folder / "video.mp4").exists() and (folder / "truth.json").exists()
            and stored.exists() and stored.read_text().strip() == key)


def mark_made(folder: Path, key: str) -> None:
    (folder / KEY_FILE).write_text(key + "\n")
