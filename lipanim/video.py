"""Video files through PyAV: H.264 MP4 writing (atomic, SPEC §6) and frame reading.

Frames are (H, W, 3) uint8 RGB, row 0 at the top, turned as the file's display matrix says
(a phone held upright records its frames on their side with a 90° rotation to show them by):
as players show them, so that tracks are in the pixels a user sees. Frame i of a video at
``fps`` is at t = i / fps (SPEC §2), whatever the file's own timestamps say.
"""

import contextlib
import logging
import os
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import numpy as np

from lipanim.errors import in_file

log = logging.getLogger("lipanim")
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
    """The first video stream's frame rate, size as shown (turned by its display matrix) and
    frame count; InputError if unreadable."""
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
        width, height = stream.codec_context.width, stream.codec_context.height
        if _quarter_turns(_first_rotation(container, stream)) % 2:
            width, height = height, width
        return VideoInfo(fps=float(rate), width=width, height=height, frames=frames)


def _first_rotation(container, stream) -> float:
    """Degrees counter-clockwise that the first frame is shown turned by (0 if none)."""
    try:
        for frame in container.decode(stream):
            return frame.rotation
    except av.error.FFmpegError:
        pass  # read_frames says so
    return 0


def _quarter_turns(rotation: float) -> int:
    """Quarter turns counter-clockwise (0-3) for a display ``rotation`` in degrees; 0 for
    one that is not a multiple of 90 (the frames are then read as stored)."""
    return int(round(rotation / 90.0)) % 4 if rotation % 90 == 0 else 0


def read_frames(path: str | os.PathLike) -> Iterator[np.ndarray]:
    """The frames (H, W, 3) uint8 RGB of the first video stream, in order, turned as its
    display matrix says."""
    container = _open(path)
    try:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        warned = False
        try:
            for frame in container.decode(stream):
                image = frame.to_ndarray(format="rgb24")
                turns = _quarter_turns(frame.rotation)
                if frame.rotation % 90 and not warned:
                    log.warning("%s: shown turned by %g°, not a multiple of 90°: read as "
                                "stored", path, frame.rotation)
                    warned = True
                yield np.ascontiguousarray(np.rot90(image, turns)) if turns else image
        except av.error.FFmpegError as e:
            raise in_file(path, f"cannot decode video ({e})") from None
    finally:
        container.close()
