"""Video files through PyAV: H.264 MP4 writing (atomic, SPEC §6) and frame reading.

Frames are (H, W, 3) uint8 RGB, row 0 at the top. Frame i of a video at ``fps`` is at
t = i / fps (SPEC §2), whatever the file's own timestamps say.
"""

import contextlib
import os
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import numpy as np

from lipanim.errors import in_file

PRESETS = ("ultrafast", "superfast", "veryfast", "faster", "fast", "medium", "slow", "slower",
           "veryslow")


class Mp4Writer:
    """Encodes frames into an open MP4 container; made by :func:`mp4_writer`."""

    def __init__(self, container, stream, width: int, height: int):
        self._container = container
        self._stream = stream
        self.width, self.height = width, height
        self.frames = 0

    def write(self, image: np.ndarray) -> None:
        """Append one frame, ``image`` (height, width, 3) uint8 RGB."""
        if image.shape != (self.height, self.width, 3) or image.dtype != np.uint8:
            raise ValueError(
                f"frames must be ({self.height}, {self.width}, 3) uint8, got "
                f"{image.shape} {image.dtype}"
            )
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
        frame.pts = self.frames
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self.frames += 1

    def _finish(self) -> None:
        for packet in self._stream.encode(None):
            self._container.mux(packet)


@contextlib.contextmanager
def mp4_writer(
    path: str | os.PathLike,
    *,
    fps: float,
    width: int,
    height: int,
    crf: int = 18,
    preset: str = "medium",
) -> Iterator[Mp4Writer]:
    """Write an H.264 (libx264, yuv420p, ``+faststart``) MP4 at ``path``, atomically.

    Frames go to a temporary file in the same folder, renamed to ``path`` when the block
    ends without error; on any error the temporary file is removed and an existing ``path``
    is left untouched. ``width`` and ``height`` must be even (4:2:0 chroma).
    """
    path = Path(path)
    if width <= 0 or height <= 0 or width % 2 or height % 2:
        raise ValueError(f"H.264 yuv420p needs an even width and height, got {width}×{height}")
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise in_file(path, f"output folder {folder} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    os.close(fd)
    try:
        rate = Fraction(fps).limit_denominator(1001 * 1000)
        with av.open(tmp, "w", format="mp4", options={"movflags": "+faststart"}) as container:
            stream = container.add_stream("libx264", rate=rate)
            stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
            stream.time_base = 1 / rate
            stream.options = {"crf": str(crf), "preset": preset}
            writer = Mp4Writer(container, stream, width, height)
            yield writer
            writer._finish()
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@dataclass(frozen=True)
class VideoInfo:
    """A video stream's ``fps``, ``width``, ``height`` (px) and ``frames`` (from its
    duration where the container does not count them, as Matroska and WebM do not; 0 if
    unknown)."""

    fps: float
    width: int
    height: int
    frames: int


def _open(path) -> "av.container.InputContainer":
    path = Path(path)
    if not path.exists():
        raise in_file(path, "no such file")
    if path.is_dir():
        raise in_file(path, "is a folder, not a video")
    try:
        container = av.open(str(path))
    except (av.error.FFmpegError, UnicodeDecodeError, ValueError) as e:
        raise in_file(path, f"not a readable video ({e.__class__.__name__})") from None
    if not container.streams.video:
        container.close()
        raise in_file(path, "has no video stream")
    return container


def probe(path: str | os.PathLike) -> VideoInfo:
    """The first video stream's frame rate, size and frame count; InputError if unreadable."""
    with _open(path) as container:
        stream = container.streams.video[0]
        rate = stream.average_rate or stream.guessed_rate or stream.base_rate
        if not rate:
            raise in_file(path, "video stream has no frame rate")
        frames = int(stream.frames or 0)
        if not frames and stream.duration and stream.time_base:
            frames = round(float(stream.duration * stream.time_base) * float(rate))
        elif not frames and container.duration:
            frames = round(container.duration / av.time_base * float(rate))
        return VideoInfo(fps=float(rate), width=stream.codec_context.width,
                         height=stream.codec_context.height, frames=frames)


def read_frames(path: str | os.PathLike) -> Iterator[np.ndarray]:
    """The frames (H, W, 3) uint8 RGB of the first video stream, in order."""
    container = _open(path)
    try:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        try:
            for frame in container.decode(stream):
                yield frame.to_ndarray(format="rgb24")
        except av.error.FFmpegError as e:
            raise in_file(path, f"cannot decode video ({e})") from None
    finally:
        container.close()
