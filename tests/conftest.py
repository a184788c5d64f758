import json

import numpy as np
import pytest
from click.testing import CliRunner

from lipanim import synth
from lipanim.cli import cli
from lipanim.markers import MARKER_NAMES


@pytest.fixture
def run():
    """Run ``lipanim ARGS...`` in-process; returns click's Result (exit_code, stdout, stderr)."""
    runner = CliRunner()

    def invoke(*args):
        return runner.invoke(cli, [str(a) for a in args], catch_exceptions=False)

    return invoke


def keys_document(count=9, rate=8.0, velocities=True, seed=0):
    """A valid keys.json document (dict) from synthetic speech."""
    t = np.arange(count) / rate
    x = synth.lip_motion(t, seed=seed)
    records = [{"t": float(ti), "points": xi.tolist()} for ti, xi in zip(t, x, strict=True)]
    if velocities:
        v = np.gradient(x, t, axis=0)
        for record, vi in zip(records, v, strict=True):
            record["velocities"] = vi.tolist()
    return {"format": "lipanim.keys", "version": 1, "units": "m",
            "markers": list(MARKER_NAMES), "keys": records}


@pytest.fixture
def keys_file(tmp_path):
    def write(document=None, name="keys.json"):
        path = tmp_path / name
        text = document if isinstance(document, str) else json.dumps(
            keys_document() if document is None else document)
        path.write_text(text)
        return path

    return write
