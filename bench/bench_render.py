"""Rendering benchmark: lipanim's per-frame pipeline against raw pyrender, and MP4 encoding.

The mesh is the 53k-vertex menpo3d template (../shared/data), framed like a preview's mouth
view at 640×480 with 4× MSAA. "Raw pyrender" renders the same static mesh (normals computed
once) through ``pyrender.OffscreenRenderer`` in the same run: the floor any per-frame work
stands on. lipanim's pipeline per frame: new vertex positions, vertex normals, buffer
overwrite, render, read back.
"""

import math
import time
from pathlib import Path

import numpy as np
import trimesh

from lipanim import render, video

TEMPLATE = Path(__file__).resolve().parents[2] / "shared" / "data" / "faces" / (
    "menpo3d_template.ply")
WIDTH, HEIGHT = 640, 480
FRAMES = 30
ENCODE_FRAMES = 150
MSAA = 4


def _template():
    mesh = trimesh.load(TEMPLATE, process=False)
    return np.asarray(mesh.vertices) * 1e-6, np.asarray(mesh.faces)


def _motion(rest: np.ndarray, count: int) -> np.ndarray:
    """(count, V, 3) float32: the lower face opening and closing (a few mm)."""
    lower = np.clip((0.0 - rest[:, 1]) / 0.05, 0.0, 1.0)[:, None]
    phases = np.sin(np.linspace(0, 2 * math.pi, count, endpoint=False))
    return np.stack([rest + 0.006 * p * lower * np.array([0, -1.0, 0]) for p in phases]).astype(
        np.float32)


def _median_fps(steps: dict, frames: int) -> dict:
    """frames/s of each step (name → f(i)), from the median of per-frame times.

    The steps take turns frame by frame, so a load change on the machine hits all alike.
    """
    for f in steps.values():
        f(0)  # warm up (shader compilation, first upload)
    times = {name: [] for name in steps}
    for i in range(frames):
        for name, f in steps.items():
            started = time.perf_counter()
            f(i)
            times[name].append(time.perf_counter() - started)
    return {name: 1.0 / float(np.median(t)) for name, t in times.items()}


def _raw_scene(rest, faces, camera):
    """pyrender's own scene of the static mesh, lit like MeshRenderer's."""
    import pyrender

    mesh = pyrender.Mesh([pyrender.Primitive(
        positions=rest.astype(np.float32), normals=render.vertex_normals(rest, faces),
        indices=faces.astype(np.int32),
        material=pyrender.MetallicRoughnessMaterial(
            baseColorFactor=[*render.srgb_to_linear(render.SKIN), 1.0], metallicFactor=0.0,
            roughnessFactor=0.7, doubleSided=True))])
    scene = pyrender.Scene(bg_color=[0, 0, 0, 1], ambient_light=[0.35] * 3)
    scene.add(mesh)
    pose = render.gl_camera_pose(camera.R, camera.t)
    scene.add(render.gl_intrinsics(camera.K, znear=0.005, zfar=50.0), pose=pose)
    scene.add(pyrender.DirectionalLight(intensity=3.0), pose=pose)
    return scene


def render_table() -> list[str]:
    import pyrender

    rest, faces = _template()
    camera = render.frontal_camera(rest, width=WIDTH, height=HEIGHT, margin=1.1)
    frames = _motion(rest, FRAMES)
    normals_of = render.VertexNormals(faces, len(rest))
    scene = _raw_scene(rest, faces, camera)
    offscreen = pyrender.OffscreenRenderer(WIDTH, HEIGHT)
    try:
        with render.MeshRenderer(faces, rest, camera, msaa=MSAA) as renderer, \
                render.MeshRenderer(faces, rest, camera, msaa=0) as no_msaa:
            fps = _median_fps({
                "raw": lambda i: offscreen.render(scene),
                "static": lambda i: renderer.render(),
                "pipeline": lambda i: renderer.render(frames[i]),
                "no msaa": lambda i: no_msaa.render(frames[i]),
                "normals": lambda i: normals_of(frames[i]),
            }, FRAMES)
            images = [renderer.render(frames[i]) for i in range(FRAMES)]
    finally:
        offscreen.delete()
    raw, static, pipeline, normals = (fps[k] for k in ("raw", "static", "pipeline", "normals"))

    encode = {}
    out = Path(__file__).resolve().parent / "out"
    out.mkdir(exist_ok=True)
    for preset in ("medium", "veryfast"):
        started = time.perf_counter()  # the whole file: encoder start-up and flush included
        with video.mp4_writer(out / "bench_render.mp4", fps=30.0, width=WIDTH,
                              height=HEIGHT, preset=preset) as writer:
            for i in range(ENCODE_FRAMES):
                writer.write(images[i % FRAMES])
        encode[preset] = ENCODE_FRAMES / (time.perf_counter() - started)
    (out / "bench_render.mp4").unlink()

    return [
        f"Mesh: menpo3d template, {len(rest):,} vertices, {len(faces):,} triangles; "
        f"{WIDTH}×{HEIGHT}, {MSAA}× MSAA, Mesa llvmpipe (EGL); {FRAMES} frames each.",
        "",
        "| step | frames/s | × raw pyrender |",
        "|---|---|---|",
        f"| raw pyrender, static mesh (`OffscreenRenderer.render`) | {raw:.1f} | 1.00 |",
        f"| lipanim `MeshRenderer.render()`, static mesh | {static:.1f} | {static / raw:.2f} |",
        f"| lipanim pipeline: move vertices + normals + upload + render + read back "
        f"| {pipeline:.1f} | {pipeline / raw:.2f} |",
        f"| the same pipeline without MSAA (`render.msaa: 0`) | {fps['no msaa']:.1f} | "
        f"{fps['no msaa'] / raw:.2f} |",
        f"| vertex normals alone (float32, sparse operators) | {normals:.0f} | |",
        f"| MP4 encode, libx264 yuv420p crf 18, preset medium | {encode['medium']:.0f} | |",
        f"| MP4 encode, libx264 yuv420p crf 18, preset veryfast | {encode['veryfast']:.0f} | |",
    ]


def main() -> list[str]:
    return ["## Rendering speed", ""] + render_table()


if __name__ == "__main__":
    print("\n".join(main()))
