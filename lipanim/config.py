"""Settings: one frozen dataclass per stage, defaults in code, YAML overrides.

``configs/default.yaml`` is generated from these classes (``lipanim config --defaults``) and a
test checks that it matches. A YAML file given with ``--config`` overrides any subset; an
unknown section or key, or a value of the wrong type or outside its choices, is an error.
"""

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from lipanim.errors import in_file


def _setting(default, help: str, choices: tuple | None = None, above=None):
    """A setting with its one-line help, its allowed choices, or a strict lower bound."""
    return field(default=default, metadata={"help": help, "choices": choices, "above": above})


@dataclass(frozen=True)
class TrackConfig:
    """Marker tracking in video (`lipanim track`, SPEC §1 step 1)."""

    marker_colour: str = _setting(
        "green", "colour of the stickers (the centre of the hue range)",
        choices=("green", "blue", "red", "yellow", "cyan", "magenta"))
    hue_tolerance: float = _setting(
        35.0, "half-width of the sticker hue range (degrees of 360)", above=0)
    min_saturation: float = _setting(0.4, "least HSV saturation of a sticker pixel (0 … 1)")
    min_value: float = _setting(0.15, "least HSV value (brightness) of a sticker pixel (0 … 1)")
    min_area: float = _setting(6.0, "smallest sticker blob (px², full resolution)", above=0)
    max_area: float = _setting(5000.0, "largest sticker blob (px², full resolution)", above=0)
    start_frames: int = _setting(
        150, "frames searched first for one showing all 16 markers to label them (later "
        "ones are searched too; up to this many before it are tracked backwards)",
        above=0)
    gate: float = _setting(
        0.35, "largest distance of a refined marker from its (aligned) prediction, as a "
        "fraction of the median nearest-marker distance at labelling", above=0)
    reacquire_gate: float = _setting(
        0.4, "the same for a lost marker coming back (predicted from the others)", above=0)
    min_area_ratio: float = _setting(
        0.5, "a marker showing less than this fraction of its usual area (partly hidden) is "
        "reported lost", above=0)
    stride: int = _setting(
        0, "blob detection on every n-th pixel (centres are then refined at full "
        "resolution); 0 = 2 for stickers of radius >= 3.5 px, else 1", above=-1)
    smooth: int = _setting(
        0, "centred Savitzky-Golay smoothing window (frames, degree 2; no lag); 0 = off",
        above=-1)


@dataclass(frozen=True)
class InterpConfig:
    """Homotopy interpolation between keyframes (SPEC §3)."""

    fps: float = _setting(30.0, "output frame rate of interpolated motion (frames/s)", above=0)
    blend_n: float = _setting(
        0.0, "blending parameter n > -1: R(1/2) = (1+n)/(2+n); larger n favours the later key",
        above=-1.0,
    )
    mode: str = _setting(
        "paper",
        "paper: per-marker cylindrical frame (= Cartesian); ring: polar about the mouth axis",
        choices=("paper", "ring"),
    )
    velocity: str = _setting(
        "auto",
        "key velocities: auto (given if the keys have them, else central), given, backward, "
        "central, dense",
        choices=("auto", "given", "backward", "central", "dense"),
    )
    dense_half_window: float = _setting(
        0.1, "dense velocities: half-width of the local polynomial fit (s)", above=0
    )
    dense_order: int = _setting(2, "dense velocities: degree of the local polynomial", above=0)


@dataclass(frozen=True)
class MuscleConfig:
    """Orbicularis-oris wireframe (SPEC §4)."""

    ring: str = _setting(
        "linear",
        "points between markers: linear (the paper) or spline (closed periodic cubic)",
        choices=("linear", "spline"),
    )


@dataclass(frozen=True)
class ModelConfig:
    """Face models (SPEC §5)."""

    path: str = _setting(
        "", "face mesh (.ply/.obj/.glb) used when --model is not given; empty: the bundled "
        "template (data/models/template.ply)")
    units: str = _setting(
        "", "unit of the model's coordinates when --model-units is not given; empty: the "
        "sidecar's units, else m", choices=("", "m", "cm", "mm", "um"))


@dataclass(frozen=True)
class DeformConfig:
    """Face mesh deformation by the markers (SPEC §5)."""

    radius: float = _setting(
        0.03, "geodesic distance (m) from the outer lip contour beyond which nothing moves; "
        "the falloff to 0 starts at half of it", above=0)
    weights: str = _setting(
        "harmonic", "harmonic (bounded, never overshoots) or biharmonic (smoother, can "
        "overshoot near close markers)", choices=("harmonic", "biharmonic"))
    follow_rings: bool = _setting(
        True, "surface paths between neighbouring markers follow the muscle ring "
        "(muscle.ring); false: only the 16 marker vertices are constrained")


@dataclass(frozen=True)
class AnimateConfig:
    """`lipanim animate`: keyframes, output rate, camera (SPEC §1 steps 2–6)."""

    fps: float = _setting(30.0, "output frame rate of the point caches (frames/s)", above=0)
    key_rate: float = _setting(
        8.0, "keyframes per second sampled from tracks (the paper's 8)", above=0)
    fov_deg: float = _setting(
        40.0, "horizontal field of view (degrees) assumed when no --camera is given", above=0)
    depth: str = _setting(
        "prior", "depth of lifted markers: prior (a linear lip-motion model fitted to each "
        "frame) or camera (each marker keeps its rest depth)", choices=("prior", "camera"))
    prior_noise: float = _setting(
        0.0005, "depth prior: tracking noise at the face (m) against the model's spread",
        above=0)


@dataclass(frozen=True)
class StreamConfig:
    """Live mode (`lipanim stream`, SPEC §7); keys/s and frames/s: animate's key_rate, fps."""

    host: str = _setting("127.0.0.1", "address the receiver binds and the sender connects to")
    port: int = _setting(7460, "TCP port (the receiver takes any free one for 0)", above=-1)
    slack: float = _setting(
        0.05, "receiver: waiting for a key beyond one key interval before extrapolating "
        "(s, >= 0)")
    max_extrapolation: float = _setting(
        0.25, "receiver: longest a marker is extrapolated with its last velocity before it "
        "is held (s, >= 0)")
    hello_timeout: float = _setting(
        5.0, "receiver: a connection that sends no hello within this is closed (s)", above=0)
    idle_timeout: float = _setting(
        10.0, "receiver: a connection that sends nothing it can take for this long is closed "
        "(s)", above=0)
    max_seconds: float = _setting(
        300.0, "receiver: longest session; then it is ended and written (s; writing USD "
        "holds every frame: 190 MB per 10 s on the 53k-vertex template)", above=0)
    token: str = _setting("", "shared secret: the receiver refuses a hello without it "
                              "(empty: none)")


@dataclass(frozen=True)
class RenderConfig:
    """Preview rendering (`lipanim render`): offscreen GL, H.264 MP4."""

    width: int = _setting(640, "width of each panel (px, even)", above=0)
    height: int = _setting(480, "height of each panel (px, even)", above=0)
    fps: float = _setting(0.0, "output frame rate (frames/s); 0 = the animation's own")
    msaa: int = _setting(4, "multisample anti-aliasing samples per pixel (0 = off)", above=-1)
    view: str = _setting(
        "mouth", "what the camera frames: mouth (the markers, else the face) or face",
        choices=("mouth", "face"),
    )
    margin: float = _setting(
        1.6, "framed region's width and height as a multiple of its points' extent", above=0
    )
    fov_deg: float = _setting(20.0, "vertical field of view of the camera (degrees)", above=0)
    skin: str = _setting("#deab8f", "colour of the face mesh (sRGB hex)")
    background: str = _setting("#26262b", "background colour (sRGB hex)")
    light: float = _setting(3.0, "key light intensity (from above the camera)", above=0)
    ambient: float = _setting(0.35, "ambient light intensity (>= 0)")
    crf: int = _setting(18, "H.264 quality: 0 lossless … 51 worst (libx264 crf)", above=-1)
    preset: str = _setting(
        "medium", "libx264 speed preset (slower = smaller file)",
        choices=("ultrafast", "superfast", "veryfast", "faster", "fast", "medium", "slow",
                 "slower", "veryslow"),
    )


@dataclass(frozen=True)
class SynthConfig:
    """Synthetic helmet-camera sessions with ground truth (`lipanim synth`, SPEC §8)."""

    duration: float = _setting(10.0, "length of the session (s)", above=0)
    seed: int = _setting(0, "random seed (>= 0): the same seed gives the same session",
                         above=-1)
    fps: float = _setting(30.0, "video frame rate (frames/s)", above=0)
    width: int = _setting(640, "image width (px, even)", above=0)
    height: int = _setting(480, "image height (px, even)", above=0)
    rate: float = _setting(5.0, "speaking rate (syllables/s)", above=0)
    fast: bool = _setting(False, "fast speech: the speaking rate times 1.8")
    extreme: bool = _setting(
        False, "extreme mouth shapes mixed in: shout, hard pucker, wide grin, lips rolled in")
    fov_deg: float = _setting(45.0, "horizontal field of view of the camera (degrees)", above=0)
    distance: float = _setting(0.12, "camera distance from the mouth centre (m)", above=0)
    elevation_deg: float = _setting(
        5.0, "camera direction above (+) or below (-) the face's forward axis (degrees)")
    azimuth_deg: float = _setting(
        0.0, "camera direction towards the mouth's right corner outer_4 (+) or left (degrees)")
    roll_deg: float = _setting(
        0.0, "camera turned about its viewing axis (degrees; +: the image turns clockwise)")
    marker_color: str = _setting("#10e030", "colour of the marker stickers (sRGB hex)")
    marker_radius: float = _setting(0.0015, "radius of the round marker stickers (m)", above=0)
    missing: str = _setting(
        "", "markers left without a sticker (fallen off), comma-separated names: inner_0, …")
    skin: str = _setting("#deab8f", "colour of the face (sRGB hex)")
    background: str = _setting("#202024", "background colour (sRGB hex)")
    light: float = _setting(3.0, "key light intensity (from above the camera)", above=0)
    ambient: float = _setting(0.35, "ambient light intensity (>= 0)")
    msaa: int = _setting(4, "multisample anti-aliasing samples per pixel (0 = off)", above=-1)
    noise: bool = _setting(False, "add Gaussian sensor noise (noise_sigma)")
    noise_sigma: float = _setting(4.0, "sensor noise standard deviation (grey levels of 255)")
    blur: bool = _setting(False, "motion blur: average blur_samples renders over the shutter")
    blur_shutter: float = _setting(
        0.5, "exposure time as a fraction of the frame interval, centred on the frame time",
        above=0)
    blur_samples: int = _setting(5, "renders averaged per blurred frame (odd)", above=0)
    flicker: bool = _setting(False, "lighting flicker: brightness varies by flicker_amount")
    flicker_amount: float = _setting(0.08, "largest relative brightness change of flicker")
    occlusion: bool = _setting(
        False, "occluders (a finger, a microphone) cross the mouth now and then")
    occluders: int = _setting(3, "number of occlusion events in the session", above=0)
    crf: int = _setting(23, "H.264 quality: 0 lossless … 51 worst (libx264 crf)", above=-1)
    preset: str = _setting(
        "medium", "libx264 speed preset (slower = smaller file)",
        choices=("ultrafast", "superfast", "veryfast", "faster", "fast", "medium", "slow",
                 "slower", "veryslow"),
    )


@dataclass(frozen=True)
class Config:
    """Every tunable of lipanim, by stage."""

    track: TrackConfig = field(default_factory=TrackConfig)
    interp: InterpConfig = field(default_factory=InterpConfig)
    muscle: MuscleConfig = field(default_factory=MuscleConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    deform: DeformConfig = field(default_factory=DeformConfig)
    animate: AnimateConfig = field(default_factory=AnimateConfig)
    stream: StreamConfig = field(default_factory=StreamConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    synth: SynthConfig = field(default_factory=SynthConfig)


def load_config(path: str | Path | None = None) -> Config:
    """Defaults, overridden by the YAML file at ``path`` (if any). Errors name file and key."""
    config = Config()
    if path is None:
        return config
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise in_file(path, "no such config file") from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as e:
        raise in_file(path, f"not a readable YAML file ({str(e).splitlines()[0]})") from None
    if data is None:
        return config
    if not isinstance(data, dict):
        raise in_file(path, "a config file must be a mapping of sections")
    sections = {f.name: f for f in dataclasses.fields(Config)}
    updates = {}
    for name, values in data.items():
        if name not in sections:
            raise in_file(path, f"unknown config section {name!r} (known: {', '.join(sections)})")
        if values is None:
            continue
        if not isinstance(values, dict):
            raise in_file(path, f"section {name!r} must be a mapping")
        current = getattr(config, name)
        updates[name] = dataclasses.replace(
            current, **_checked_values(path, name, type(current), values)
        )
    return dataclasses.replace(config, **updates)


def override(section, **values):
    """``section`` with the given fields replaced, skipping those that are None (unset flags)."""
    changes = {k: v for k, v in values.items() if v is not None}
    checked = _checked_values("command line", type(section).__name__, type(section), changes)
    return dataclasses.replace(section, **checked)


def _checked_values(source, section_name: str, cls, values: dict) -> dict:
    fields = {f.name: f for f in dataclasses.fields(cls)}
    checked = {}
    for key, value in values.items():
        where = f"{section_name}.{key}"
        if key not in fields:
            raise in_file(source, f"unknown setting {where!r} (known: {', '.join(fields)})")
        f = fields[key]
        kind = type(f.default)
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if type(value) is not kind:
            raise in_file(source, f"{where} must be {kind.__name__}, got {value!r}")
        if kind is float and not math.isfinite(value):
            raise in_file(source, f"{where} must be finite, got {value!r}")
        choices, above = f.metadata["choices"], f.metadata["above"]
        if choices and value not in choices:
            raise in_file(source, f"{where} must be one of {', '.join(choices)}; got {value!r}")
        if above is not None and not value > above:
            raise in_file(source, f"{where} must be > {above}, got {value!r}")
        checked[key] = value
    return checked


def dump_yaml(config: Config = Config()) -> str:
    """``config`` as commented YAML (the format of ``configs/default.yaml``)."""
    lines = [
        "# lipanim settings. Generated by `lipanim config --defaults`; defaults live in",
        "# lipanim/config.py. Pass a file with any subset of these to --config.",
    ]
    for section in dataclasses.fields(Config):
        value = getattr(config, section.name)
        lines += ["", f"{section.name}:  # {type(value).__doc__}"]
        for f in dataclasses.fields(value):
            item = yaml.safe_dump({f.name: getattr(value, f.name)}, default_flow_style=True)
            item = item.strip()[1:-1]
            lines.append(f"  {item}  # {f.metadata['help']}")
    return "\n".join(lines) + "\n"
