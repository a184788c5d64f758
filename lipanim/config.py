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
class Config:
    """Every tunable of lipanim, by stage."""

    interp: InterpConfig = field(default_factory=InterpConfig)
    muscle: MuscleConfig = field(default_factory=MuscleConfig)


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
