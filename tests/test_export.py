"""Point caches (SPEC §6): USD and glTF checked against the NPZ, by validators and by hand."""

import json
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest

from .conftest import keys_document

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "data" / "models"
VALIDATOR = ROOT / "node_modules" / "gltf-validator"


@pytest.fixture(scope="module")
def animated(tmp_path_factory):
    """`lipanim animate` of 2 s of synthetic speech keys on the template, to USD, GLB, NPZ."""
    from click.testing import CliRunner

    from lipanim.cli import cli

    folder = tmp_path_factory.mktemp("anim")
    keys = folder / "keys.json"
    keys.write_text(json.dumps(keys_document(count=17, rate=8.0, seed=4)))
    outs = [folder / f"lips.{ext}" for ext in ("usdc", "usda", "glb", "npz")]
    args = ["animate", str(keys), "--relative", "--fps", "24"]
    for out in outs:
        args += ["--out", str(out)]
    result = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert result.exit_code == 0, result.stderr
    with np.load(outs[3]) as npz:
        arrays = {k: npz[k] for k in npz.files}
    return folder, arrays


def test_npz_contract(animated):
    _, npz = animated
    T = len(npz["times"])
    assert T == 49 and np.allclose(np.diff(npz["times"]), 1 / 24)  # 0 … 2 s at 24 fps
    assert npz["points"].shape == (T, 53349, 3) and npz["points"].dtype == np.float32
    assert npz["faces"].shape == (106111, 3)
    assert npz["markers"].shape == (T, 16, 3) and npz["nodes"].shape == (T, 160, 3)


@pytest.mark.parametrize("name", ["lips.usdc", "lips.usda"])
def test_usd_matches_npz_and_the_contract(animated, name):
    from pxr import Sdf, Usd, UsdGeom

    folder, npz = animated
    stage = Usd.Stage.Open(str(folder / name))
    T = len(npz["times"])
    assert stage.GetTimeCodesPerSecond() == 24 and stage.GetFramesPerSecond() == 24
    assert stage.GetStartTimeCode() == 0 and stage.GetEndTimeCode() == T - 1
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/Face")
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Mesh"))
    assert mesh.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.none
    points = mesh.GetPointsAttr()
    assert points.GetTypeName() == Sdf.ValueTypeNames.Point3fArray  # float3[], not double3[]
    assert points.GetTimeSamples() == [float(i) for i in range(T)]
    faces = np.array(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
    np.testing.assert_array_equal(faces, npz["faces"])
    for i in range(0, T, 6):
        at = Usd.TimeCode(i)
        got = np.array(points.Get(at))
        assert np.abs(got - npz["points"][i]).max() <= 1e-6
        authored = np.array(mesh.GetExtentAttr().Get(at))
        computed = np.array(UsdGeom.Boundable.ComputeExtentFromPlugins(mesh, at))
        np.testing.assert_allclose(authored, computed, atol=1e-7)
    markers = UsdGeom.Points(stage.GetPrimAtPath("/Face/Markers")).GetPointsAttr()
    np.testing.assert_allclose(np.array(markers.Get(Usd.TimeCode(T - 1))), npz["markers"][-1],
                               atol=1e-6)
    muscle = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Muscle")).GetPointsAttr()
    assert len(muscle.GetTimeSamples()) == T and len(muscle.Get(Usd.TimeCode(0))) == 160


def test_usd_validation_reports_no_issue(animated):
    from pxr import Usd, UsdValidation

    folder, _ = animated
    stage = Usd.Stage.Open(str(folder / "lips.usdc"))
    context = UsdValidation.ValidationContext(
        UsdValidation.ValidationRegistry().GetOrLoadAllValidators())
    errors = context.Validate(stage)
    assert [e.GetMessage() for e in errors] == []


def read_glb(path):
    """(json, binary chunk) of a .glb, parsed by hand."""
    data = Path(path).read_bytes()
    magic, version, length = struct.unpack_from("<III", data)
    assert magic == 0x46546C67 and version == 2 and length == len(data)
    json_length, _ = struct.unpack_from("<II", data, 12)
    gltf = json.loads(data[20:20 + json_length])
    bin_length, _ = struct.unpack_from("<II", data, 20 + json_length)
    return gltf, data[28 + json_length:28 + json_length + bin_length]


def accessor_array(gltf, binary, index):
    """An accessor's values as a numpy array (dense or sparse)."""
    acc = gltf["accessors"][index]
    dtype = {5126: np.float32, 5125: np.uint32, 5123: np.uint16}[acc["componentType"]]
    width = {"SCALAR": 1, "VEC3": 3}[acc["type"]]

    def view(i, kind, count):
        v = gltf["bufferViews"][i]
        return np.frombuffer(binary, kind, count, v.get("byteOffset", 0))

    if "bufferView" in acc:
        out = view(acc["bufferView"], dtype, acc["count"] * width).reshape(acc["count"], width)
    else:
        out = np.zeros((acc["count"], width), dtype)
    if "sparse" in acc:
        s = acc["sparse"]
        kind = {5125: np.uint32, 5123: np.uint16}[s["indices"]["componentType"]]
        ids = view(s["indices"]["bufferView"], kind, s["count"])
        out = out.copy()
        out[ids] = view(s["values"]["bufferView"], dtype, s["count"] * width).reshape(-1, width)
    return out


def test_glb_morph_targets_reproduce_the_motion_with_weights_in_0_1(animated):
    folder, npz = animated
    gltf, binary = read_glb(folder / "lips.glb")
    primitive = gltf["meshes"][0]["primitives"][0]
    rest = accessor_array(gltf, binary, primitive["attributes"]["POSITION"])
    targets = np.stack([accessor_array(gltf, binary, t["POSITION"])
                        for t in primitive["targets"]])
    assert 1 <= len(targets) <= 96
    sampler = gltf["animations"][0]["samplers"][0]
    times = accessor_array(gltf, binary, sampler["input"]).ravel()
    weights = accessor_array(gltf, binary, sampler["output"]).reshape(len(times), -1)
    np.testing.assert_allclose(times, npz["times"] - npz["times"][0], atol=1e-6)
    assert weights.min() >= 0.0 and weights.max() <= 1.0
    for i in range(0, len(times), 4):
        rebuilt = rest + np.tensordot(weights[i], targets, axes=1)
        assert np.abs(rebuilt - npz["points"][i]).max() <= 1e-6
    for acc in gltf["accessors"]:
        assert "min" in acc and "max" in acc
    assert (folder / "lips.glb").stat().st_size < 12e6  # sparse targets: 53k vertices, 49 fr.


@pytest.mark.skipif(shutil.which("node") is None, reason="Node.js is not installed")
def test_gltf_validator_reports_no_error_or_warning(animated):
    if not VALIDATOR.exists():
        pytest.fail("gltf-validator missing: run `make install` (npm install)")
    folder, _ = animated
    report = json.loads(subprocess.run(
        ["node", str(ROOT / "tests" / "gltf_validate.mjs"), str(folder / "lips.glb")],
        capture_output=True, text=True, check=True).stdout)
    assert report["issues"]["numErrors"] == 0, report["issues"]["messages"]
    assert report["issues"]["numWarnings"] == 0, report["issues"]["messages"]


def test_animate_bad_inputs_leave_existing_outputs_untouched(run, tmp_path, keys_file):
    keep = tmp_path / "keep.glb"
    keep.write_bytes(b"precious")
    keys = keys_file()
    cases = [
        (("animate", keys, "--out", tmp_path / "x.fbx"), "unknown output type '.fbx'"),
        (("animate", keys, "--out", tmp_path / "nope" / "x.glb"), "does not exist"),
        (("animate", keys_file('{"format": "lipanim.traj"}', name="t.json"), "--out", keep),
         "animate reads lipanim.tracks or lipanim.keys"),
        (("animate", keys, "--model", tmp_path / "m.ply", "--out", keep), "no such file"),
        (("animate", keys, "--model", MODELS / "template.ply", "--markers",
          tmp_path / "none.json", "--out", keep), "none.json: no such file"),
    ]
    for args, message in cases:
        result = run(*args)
        assert result.exit_code == 2 and message in result.stderr, (args, result.stderr)
        assert len(result.stderr.strip().splitlines()) == 1
    assert keep.read_bytes() == b"precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.glb", "keys.json", "t.json"]


@pytest.mark.parametrize("name", ["lips.usdc", "lips.usda", "lips.glb"])
def test_render_reads_every_point_cache_lipanim_writes(animated, name, run, tmp_path):
    from lipanim.animation import load_animation

    folder, npz = animated
    anim = load_animation(folder / name)
    assert np.abs(anim.points - npz["points"]).max() <= 1e-6
    np.testing.assert_allclose(anim.times, npz["times"] - npz["times"][0], atol=1e-6)
    if name != "lips.glb":  # glTF carries no marker or muscle channels
        np.testing.assert_allclose(anim.markers, npz["markers"], atol=1e-6)
        assert anim.nodes.shape == npz["nodes"].shape
    still = tmp_path / "still.png"
    result = run("render", folder / name, "--png", still, "--frame", 5)
    assert result.exit_code == 0 and still.stat().st_size > 1000, result.stderr


def test_long_caches_are_written_a_chunk_of_frames_at_a_time_exactly(tmp_path):
    """The writers compute the vertices CHUNK frames at a time (minutes of animation never
    hold T × V points twice); frames across chunk edges come out as one deformation."""
    from lipanim import export, muscle
    from lipanim.animation import load_animation
    from lipanim.deform import displaced

    rng = np.random.default_rng(7)
    frames = 2 * export.CHUNK + 13
    rest = rng.normal(0, 0.05, (40, 3))
    markers = rng.normal(0, 0.02, (frames, 16, 3))
    cache = export.PointCache(
        fps=30.0, times=np.arange(frames) / 30, faces=np.array([[0, 1, 2], [2, 3, 0]]),
        markers=markers, nodes=muscle.nodes(markers), quads=muscle.quads(), rest=rest,
        rest_markers=markers[0], moving=np.arange(5, 25),
        weights=rng.uniform(0, 0.2, (20, 16)))
    whole = displaced(rest, cache.moving, cache.weights, cache.rest_markers, markers)
    np.testing.assert_array_equal(cache.points, whole)
    for name in ("c.npz", "c.usda"):
        export.write(tmp_path / name, cache)
        anim = load_animation(tmp_path / name)
        np.testing.assert_array_equal(anim.points, whole)
    with np.load(tmp_path / "c.npz") as npz:
        assert npz["points"].dtype == np.float32 and npz["fps"] == 30.0
        np.testing.assert_array_equal(npz["markers"], markers)
