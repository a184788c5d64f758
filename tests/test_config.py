"""Settings: defaults in code, configs/default.yaml in step with them, strict overrides."""

from pathlib import Path

import pytest

from lipanim.config import Config, dump_yaml, load_config, override
from lipanim.errors import InputError

ROOT = Path(__file__).resolve().parents[1]


def test_default_yaml_matches_the_code():
    assert (ROOT / "configs" / "default.yaml").read_text() == dump_yaml(Config())
    assert load_config(ROOT / "configs" / "default.yaml") == Config()


def test_a_file_overrides_a_subset(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("interp:\n  fps: 120\n  mode: ring\n")
    config = load_config(path)
    assert config.interp.fps == 120.0 and config.interp.mode == "ring"
    assert config.interp.blend_n == 0.0 and config.muscle == Config().muscle


@pytest.mark.parametrize(
    "text, message",
    [
        ("interpp:\n  fps: 3\n", "unknown config section 'interpp'"),
        ("interp:\n  fsp: 3\n", "unknown setting 'interp.fsp'"),
        ("interp:\n  fps: fast\n", "interp.fps must be float"),
        ("interp:\n  mode: spiral\n", "interp.mode must be one of paper, ring"),
        ("interp:\n  blend_n: -1\n", "interp.blend_n must be > -1.0"),
        ("interp:\n  dense_order: 1.5\n", "interp.dense_order must be int"),
        ("- a\n- b\n", "mapping of sections"),
        ("interp: [1, 2]\n", "section 'interp' must be a mapping"),
        ("interp: {fps: .nan}\n", "must be finite"),
        (": : :\n", "not a readable YAML file"),
    ],
)
def test_bad_config_files_name_the_file_and_the_key(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(InputError, match=str(path)) as info:
        load_config(path)
    assert message in str(info.value)


def test_missing_config_file():
    with pytest.raises(InputError, match="no such config file"):
        load_config("/nonexistent/c.yaml")


def test_override_skips_unset_and_checks_values():
    section = Config().interp
    assert override(section, fps=None, mode=None) == section
    assert override(section, fps=60).fps == 60.0
    with pytest.raises(InputError, match="must be > 0"):
        override(section, fps=0.0)
