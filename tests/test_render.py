"""Offscreen rendering, MP4 files and `lipanim render` end to end."""

import json
import math

import av
import cv2
import numpy as np
import pytest
import trimesh

from lipanim import render, video
from lipanim.animation import load_animation
from lipanim.markers import MARKER_NAMES


def oblique_camera(width=96, height=72) -> render.Camera:
    """A camera at ~0.2 m looking at the origin from up-right, with fx ≠ fy and an off-centre
    principal point: every part of K and [R | t] matters."""
    eye = np.array([0.04, 0.03, 0.2])
    K = np.array([[210.0, 0.0, 51.3], [0.0, 190.0, 33.8], [0.0, 0.0, 1.0]])
    R = _look_at(eye, np.zeros(3))
    return render.Camera(K=K, R=R, t=-R @ eye, width=width, height=height)


def _look_at(eye, target) -> np.ndarray:
    """OpenCV rotation (rows: camera x, y, z in model space) looking from eye at target."""
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 1.0, 0.0])  # model up is image up, so camera y (down) ≈ −Y
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


SQUARE = np.array([[-0.02, -0.015, 0.0], [0.025, -0.015, 0.0], [0.025, 0.02, 0.005],
                   [-0.02, 0.02, 0.005]])
SQUARE_FACES = np.array([[0, 1, 2], [0, 2, 3]])
BLACK = (0.0, 0.0, 0.0)


def mask_of(image: np.ndarray) -> np.ndarray:
    return image.max(axis=2) > 0


def polygon_centroid(uv: np.ndarray) -> np.ndarray:
    x, y = uv[:, 0], uv[:, 1]
    cross = x * np.roll(y, -1) - np.roll(x, -1) * y
    area = cross.sum() / 2
    return np.array([((x + np.roll(x, -1)) * cross).sum(),
                     ((y + np.roll(y, -1)) * cross).sum()]) / (6 * area)


def test_silhouette_lands_where_k_r_t_project_it():
    camera = oblique_camera()
    uv = camera.project(SQUARE)
    with render.MeshRenderer(SQUARE_FACES, SQUARE, camera, msaa=0, background=BLACK) as r:
        image = r.render()
    assert image.shape == (72, 96, 3) and image.dtype == np.uint8
    ys, xs = np.nonzero(mask_of(image))
    # a pixel is covered when its centre is inside the projected quad (pixel centres at
    # integer coordinates): the mask's bounding box is the quad's, rounded inwards
    assert abs(xs.min() - uv[:, 0].min()) <= 1 and abs(xs.max() - uv[:, 0].max()) <= 1
    assert abs(ys.min() - uv[:, 1].min()) <= 1 and abs(ys.max() - uv[:, 1].max()) <= 1
    centroid = np.array([xs.mean(), ys.mean()])
    assert np.abs(centroid - polygon_centroid(uv)).max() < 0.5
    assert abs(len(xs) - abs(polygon_area(uv))) < 0.05 * len(xs)


def polygon_area(uv):
    x, y = uv[:, 0], uv[:, 1]
    return (x * np.roll(y, -1) - np.roll(x, -1) * y).sum() / 2


def test_frontal_camera_frames_the_points_upright():
    points = np.array([[-0.03, -0.02, 0.01], [0.03, 0.02, 0.0], [0.0, 0.025, -0.01]])
    camera = render.frontal_camera(points, width=64, height=48, margin=1.2)
    uv = camera.project(points)
    assert (uv[:, 0] > 0).all() and (uv[:, 0] < 63).all()
    assert (uv[:, 1] > 0).all() and (uv[:, 1] < 47).all()
    assert uv[1, 0] > uv[0, 0]  # +X is image right
    assert uv[1, 1] < uv[0, 1]  # +Y is image up
    assert camera.centre[2] > points[:, 2].max()  # on the +Z side, in front of the face
    # the wider extent fills 1/margin of the image at the front plane
    front = camera.project(np.array([[-0.03, 0.0, 0.01], [0.03, 0.0, 0.01]]))
    assert front[1, 0] - front[0, 0] == pytest.approx(64 / 1.2, rel=1e-9)


def test_gl_pose_is_the_camera_to_model_transform():
    camera = oblique_camera()
    pose = render.gl_camera_pose(camera.R, camera.t)
    assert np.allclose(pose[:3, 3], camera.centre)
    forward_model = camera.R.T @ [0.0, 0.0, 1.0]  # OpenCV +z
    assert np.allclose(-pose[:3, 2], forward_model)  # OpenGL looks down its −z


def test_in_place_update_equals_a_fresh_renderer():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.03)
    rest, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    moved = rest * [1.0, 1.3, 0.8] + [0.004, -0.002, 0.0]
    camera = render.frontal_camera(rest, width=80, height=64, margin=1.6)
    with render.MeshRenderer(faces, rest, camera) as r:
        at_rest = r.render()
        updated = r.render(moved)
        again = r.render()
    with render.MeshRenderer(faces, moved, camera) as fresh:
        expected = fresh.render()
    assert np.abs(updated.astype(int) - at_rest).max() > 50  # it did move
    assert np.abs(updated.astype(int) - expected).max() <= 1
    assert np.array_equal(again, updated)  # render() without vertices keeps the last pose


def test_vertex_normals_match_trimesh():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    rng = np.random.default_rng(0)
    v = np.asarray(sphere.vertices) * rng.uniform(0.97, 1.03, size=(len(sphere.vertices), 1))
    faces = np.asarray(sphere.faces)
    mesh = trimesh.Trimesh(v, faces, process=False)
    ours = render.vertex_normals(v, faces)
    area_weighted = trimesh.geometry.mean_vertex_normals(
        len(v), faces, mesh.face_normals * mesh.area_faces[:, None])
    assert np.abs(ours - area_weighted).max() < 1e-12
    # trimesh's default weights by angle; on the unperturbed sphere both are within 1° of
    # the radius (outwards)
    exact = render.vertex_normals(sphere.vertices, faces)
    for other in (sphere.vertex_normals, sphere.vertices / 0.05):
        cosine = np.clip((exact * other).sum(axis=1), -1, 1)
        assert np.degrees(np.arccos(cosine)).max() < 1.0
    float32 = render.VertexNormals(faces, len(v))(v.astype(np.float32))
    assert float32.dtype == np.float32 and np.abs(float32 - ours).max() < 1e-5
    assert np.allclose(np.linalg.norm(ours, axis=1), 1.0)


def test_unused_vertex_gets_a_zero_normal():
    v = np.vstack([SQUARE, [[1.0, 1.0, 1.0]]])
    n = render.vertex_normals(v, SQUARE_FACES)
    assert np.array_equal(n[4], [0.0, 0.0, 0.0]) and np.isfinite(n).all()


def test_marker_spheres_move_and_hide():
    camera = render.frontal_camera(SQUARE, width=96, height=72, margin=1.5)
    with render.MeshRenderer(SQUARE_FACES, SQUARE, camera, msaa=0, background=BLACK,
                             color=(0.5, 0.5, 0.5)) as r:
        points = np.array([[0.01, 0.01, 0.01], [np.nan, 0.0, 0.0]])
        handle = r.add_points(points, radius=0.002, color=(1.0, 0.0, 0.0))

        def red_centroid():
            image = r.render()
            ys, xs = np.nonzero((image[..., 0] > 120) & (image[..., 1] < 60))
            return np.array([xs.mean(), ys.mean()]), len(xs)

        centroid, area = red_centroid()
        assert np.abs(centroid - camera.project(points[:1])[0]).max() < 0.7
        moved = np.array([[-0.01, -0.005, 0.01], [np.nan, np.nan, np.nan]])
        r.set_points(handle, moved)
        centroid, area_moved = red_centroid()
        assert np.abs(centroid - camera.project(moved[:1])[0]).max() < 0.7
        assert abs(area_moved - area) <= 0.2 * area  # one sphere, the NaN one stays hidden


def test_bad_renderer_arguments():
    camera = render.frontal_camera(SQUARE, width=32, height=32)
    with pytest.raises(ValueError, match="faces must be integer vertex indices"):
        render.MeshRenderer(np.array([[0, 1, 9]]), SQUARE, camera)
    with pytest.raises(ValueError, match="exceeds"):
        render.MeshRenderer(SQUARE_FACES, SQUARE, camera, msaa=1024)
    with render.MeshRenderer(SQUARE_FACES, SQUARE, camera) as r, \
            pytest.raises(ValueError, match=r"vertices must be \(4, 3\)"):
        r.render(SQUARE[:3])


# --- MP4 --------------------------------------------------------------------------------------


def gradient_frames(count, width=64, height=48):
    x = np.linspace(0, 1, width)[None, :, None]
    y = np.linspace(0, 1, height)[:, None, None]
    return [np.clip(255 * np.concatenate([x + 0 * y, y + 0 * x, (x + y) / 2 * 0 + i / count],
                                         axis=2), 0, 255).astype(np.uint8) for i in range(count)]


def top_level_boxes(path) -> list[bytes]:
    data, boxes, at = path.read_bytes(), [], 0
    while at + 8 <= len(data):
        size = int.from_bytes(data[at : at + 4], "big")
        boxes.append(data[at + 4 : at + 8])
        at += size if size >= 8 else len(data)
    return boxes


def test_mp4_is_h264_yuv420p_faststart_with_every_frame(tmp_path):
    out = tmp_path / "v.mp4"
    frames = gradient_frames(7)
    with video.mp4_writer(out, fps=12.5, width=64, height=48) as writer:
        for frame in frames:
            writer.write(frame)
    with av.open(str(out)) as container:
        stream = container.streams.video[0]
        assert stream.codec_context.name == "h264"
        assert stream.codec_context.pix_fmt == "yuv420p"
        assert (stream.codec_context.width, stream.codec_context.height) == (64, 48)
        assert float(stream.average_rate) == pytest.approx(12.5)
        decoded = [f.to_ndarray(format="rgb24") for f in container.decode(stream)]
    assert len(decoded) == 7
    assert np.abs(decoded[3].astype(int) - frames[3]).mean() < 3
    boxes = top_level_boxes(out)
    assert boxes.index(b"moov") < boxes.index(b"mdat")  # +faststart: playable while loading
    assert video.probe(out) == video.VideoInfo(fps=12.5, width=64, height=48, frames=7)
    assert len(list(video.read_frames(out))) == 7
    assert list(tmp_path.iterdir()) == [out]


@pytest.mark.parametrize("name, codec", [("clip.mkv", "ffv1"), ("clip.webm", "libvpx-vp9")])
def test_probe_counts_the_frames_of_containers_that_do_not(tmp_path, name, codec):
    """Matroska and WebM hold no frame count: the probe takes it from the duration (the
    progress bar of `track` and `stream send` needs it), and the frames read are those."""
    out = tmp_path / name
    with av.open(str(out), "w") as container:
        stream = container.add_stream(codec, rate=24)
        stream.width, stream.height, stream.pix_fmt = 64, 48, "yuv420p"
        for i in range(40):
            image = np.full((48, 64, 3), 6 * i, dtype=np.uint8)
            container.mux(stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")))
        container.mux(stream.encode())
    with av.open(str(out)) as container:
        assert not container.streams.video[0].frames  # the container does not count them
    assert video.probe(out) == video.VideoInfo(fps=24.0, width=64, height=48, frames=40)
    assert len(list(video.read_frames(out))) == 40


@pytest.mark.parametrize("rotation, turns", [(90, 1), (-90, 3), (180, 2), (45, 0)])
def test_frames_are_read_turned_as_the_display_matrix_says(tmp_path, caplog, rotation, turns):
    """A phone stores its frames on their side with a rotation to show them by: read as
    shown (counter-clockwise ``rotation`` degrees), and probed at the size shown; a
    rotation that is no multiple of 90° is read as stored, with a warning."""
    out = tmp_path / "turned.mp4"
    stored = np.zeros((48, 64, 3), dtype=np.uint8)
    stored[:8, :16] = 255  # the top left corner, white
    with av.open(str(out), "w") as container:
        stream = container.add_stream("libx264", rate=24)
        stream.width, stream.height, stream.pix_fmt = 64, 48, "yuv420p"
        stream.set_display_rotation(rotation)
        for _ in range(3):
            container.mux(stream.encode(av.VideoFrame.from_ndarray(stored, format="rgb24")))
        container.mux(stream.encode())
    with caplog.at_level("WARNING", logger="lipanim"):
        frames = list(video.read_frames(out))
    shown = np.rot90(stored, turns)
    assert len(frames) == 3 and frames[0].shape == shown.shape
    assert np.abs(frames[0].astype(int) - shown).mean() < 3
    info = video.probe(out)
    assert (info.height, info.width) == shown.shape[:2]
    assert ("not a multiple of 90°: read as stored" in caplog.text) == (rotation == 45)


def test_failed_mp4_write_leaves_the_old_file_and_no_temporary(tmp_path):
    out = tmp_path / "v.mp4"
    out.write_bytes(b"precious")
    with pytest.raises(RuntimeError), video.mp4_writer(out, fps=10, width=64, height=48) as w:
        w.write(gradient_frames(1)[0])
        raise RuntimeError("interrupted")
    assert out.read_bytes() == b"precious" and list(tmp_path.iterdir()) == [out]
    with pytest.raises(ValueError, match="even"):
        with video.mp4_writer(out, fps=10, width=63, height=48):
            pass


# --- lipanim render ---------------------------------------------------------------------------

T = 10
FPS = 10.0
WIDTH, HEIGHT = 128, 96


def mouth_ring(r: float, radius: float = 0.05) -> np.ndarray:
    """8 markers in SPEC order on a sphere's front: 0 image-left corner, 2 upper middle."""
    angle = np.arange(8) / 8 * 2 * np.pi
    z = math.sqrt(radius**2 - r**2)
    return np.stack([-r * np.cos(angle), r * np.sin(angle), np.full(8, z)], axis=1)


def animation_arrays():
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    rest, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    markers0 = np.concatenate([mouth_ring(0.02), mouth_ring(0.01)])
    points, markers = [], []
    for i in range(T):
        drop = 0.008 * math.sin(math.pi * i / (T - 1))  # the jaw opens and closes
        weight = lambda p: np.clip(-p[:, 1] / 0.05, 0, 1) * (p[:, 2] > 0)  # noqa: E731
        points.append(rest - drop * weight(rest)[:, None] * [0, 1, 0])
        markers.append(markers0 - drop * weight(markers0)[:, None] * [0, 1, 0])
    return {"points": np.array(points, dtype=np.float32), "times": np.arange(T) / FPS,
            "faces": faces, "markers": np.array(markers)}


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """anim.npz, a 12-frame grey source video (176×144) and tracks.json for it."""
    folder = tmp_path_factory.mktemp("render_inputs")
    np.savez(folder / "anim.npz", **animation_arrays())
    with video.mp4_writer(folder / "src.mp4", fps=FPS, width=176, height=144) as writer:
        for i in range(12):
            writer.write(np.full((144, 176, 3), 100 + 5 * i, dtype=np.uint8))
    frames = []
    for i in range(12):
        points = [[40.0 + 8 * j, 30.0 + 3 * i] for j in range(16)]
        points[5] = None  # lost
        frames.append({"t": i / FPS, "points": points, "confidence": [0.9] * 16})
    tracks = {"format": "lipanim.tracks", "version": 1, "video": "src.mp4", "fps": FPS,
              "image_size": [176, 144], "markers": list(MARKER_NAMES), "frames": frames}
    (folder / "tracks.json").write_text(json.dumps(tracks))
    return folder


def decode(path) -> list[np.ndarray]:
    return list(video.read_frames(path))


def test_render_side_by_side_with_video_and_tracks(run, inputs, tmp_path):
    out, still = tmp_path / "preview.mp4", tmp_path / "still.png"
    result = run("render", inputs / "anim.npz", "-o", out, "--video", inputs / "src.mp4",
                 "--tracks", inputs / "tracks.json", "--png", still, "--frame", 4,
                 "--width", WIDTH, "--height", HEIGHT)
    assert result.exit_code == 0, result.stderr
    info = video.probe(out)
    assert (info.width, info.height, info.frames, info.fps) == (3 * WIDTH, HEIGHT, T, FPS)
    frames = decode(out)
    png = cv2.cvtColor(cv2.imread(str(still)), cv2.COLOR_BGR2RGB)
    assert png.shape == (HEIGHT, 3 * WIDTH, 3)
    assert np.abs(png.astype(int) - frames[4]).mean() < 4  # the still is output frame 4
    # left panel: video frame 4 (grey level 120), matched by time
    scale = min(WIDTH / 176, HEIGHT / 144)
    grey = png[HEIGHT // 2 + 30, WIDTH // 2 - 30 : WIDTH // 2 - 20].astype(int)
    assert np.abs(grey - 120).max() <= 4
    # tracked marker 0 of frame 4, at (40, 42) video px, is drawn in the outer colour
    x0 = (WIDTH - round(176 * scale)) // 2
    u, v = x0 + 40 * scale, (HEIGHT - round(144 * scale)) // 2 + 42 * scale
    pixel = png[round(v), round(u)].astype(int)
    assert pixel[1] > pixel[0] + 60 and pixel[1] > pixel[2] + 60, pixel  # green
    # right panel moves with the animation; the middle (rest model) has a static face
    right = [f[:, 2 * WIDTH :].astype(int) for f in frames]
    assert np.abs(right[4] - right[0]).max() > 40
    assert "frames of 162 vertices" in result.stderr


def test_render_mesh_only_still_and_fps(run, inputs, tmp_path):
    still = tmp_path / "still.png"
    result = run("render", inputs / "anim.npz", "--png", still, "--frame", 9,
                 "--width", 64, "--height", 48)
    assert result.exit_code == 0, result.stderr
    assert cv2.imread(str(still)).shape == (48, 64, 3)
    assert list(tmp_path.iterdir()) == [still]
    out = tmp_path / "slow.mp4"
    result = run("render", inputs / "anim.npz", "-o", out, "--fps", 4, "--width", 64,
                 "--height", 48)
    assert result.exit_code == 0, result.stderr
    info = video.probe(out)
    assert (info.width, info.height, info.fps, info.frames) == (64, 48, 4.0, 4)  # 0 … 0.9 s


def test_load_animation_defaults(inputs):
    anim = load_animation(inputs / "anim.npz")
    assert anim.points.dtype == np.float32 and anim.faces.dtype == np.int32
    assert np.array_equal(anim.rest, anim.points[0]) and anim.nodes is None
    assert anim.fps == pytest.approx(FPS)


def _npz(tmp_path, name="bad.npz", **changes):
    arrays = animation_arrays()
    arrays.update(changes)
    for key in [k for k, v in arrays.items() if v is None]:
        del arrays[key]
    np.savez(tmp_path / name, **arrays)
    return tmp_path / name


BAD = {
    "unknown extension": (lambda d: d / "anim.obj", None, "unknown animation format '.obj'"),
    "missing file": (lambda d: d / "none.npz", None, "no such file"),
    "not an npz": (lambda d: (d / "t.npz").write_text("hello") and d / "t.npz", None,
                   "not a readable NPZ file"),
    "no faces": (lambda d: _npz(d, faces=None), None, "missing array 'faces'"),
    "wrong points": (lambda d: _npz(d, points=np.zeros((T, 5, 2))), None,
                     "points must have shape (T, V, 3)"),
    "short times": (lambda d: _npz(d, times=np.arange(3.0)), None, "times must have shape"),
    "faces out of range": (lambda d: _npz(d, faces=np.array([[0, 1, 999]])), None,
                           "faces must index vertices"),
    "wrong markers": (lambda d: _npz(d, markers=np.zeros((T, 15, 3))), None,
                      "markers must have shape (10, 16, 3)"),
    "NaN points": (lambda d: _npz(d, points=np.full((T, 4, 3), np.nan)), None, "NaN"),
    "not a video": (None, ("--video", "FILE:v.mp4:junk"), "not a readable video"),
    "missing video": (None, ("--video", "nothing.mp4"), "no such file"),
    "broken tracks": (None, ("--tracks", "FILE:t.json:{}"), "format is None"),
    "odd width": (None, ("--width", "65"), "render.width must be even"),
    "frame out of range": (None, ("--png", "s.png", "--frame", "10"), "out of range"),
    "missing output folder": (None, ("-o", "nope/out.mp4"), "does not exist"),
}


@pytest.mark.parametrize("case", BAD)
def test_bad_inputs_fail_with_one_line_and_no_output(run, tmp_path, case):
    make_anim, extra, message = BAD[case]
    anim = make_anim(tmp_path) if make_anim else _npz(tmp_path, name="anim.npz")
    args = []
    for arg in extra or ():
        if arg.startswith("FILE:"):
            _, name, content = arg.split(":", 2)
            (tmp_path / name).write_text(content)
            arg = name
        args.append(str(tmp_path / arg) if arg.endswith((".mp4", ".json", ".png")) else arg)
    before = set(tmp_path.iterdir())
    out = tmp_path / "out.mp4"
    if "-o" not in args:
        args = ["-o", str(out)] + args
    result = run("render", anim, *args, "--width", 32, "--height", 32) if "--width" not in \
        args else run("render", anim, *args)
    assert result.exit_code == 2, (result.stdout, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr
    assert set(tmp_path.iterdir()) == before  # no output, no temporary


def test_render_needs_an_output_and_tracks_need_a_video(run, inputs, tmp_path):
    result = run("render", inputs / "anim.npz")
    assert result.exit_code == 2 and "nothing to write" in result.stderr
    out = tmp_path / "o.mp4"
    result = run("render", inputs / "anim.npz", "-o", out, "--tracks", inputs / "tracks.json")
    assert result.exit_code == 2 and "--tracks needs --video" in result.stderr
    assert not out.exists()
