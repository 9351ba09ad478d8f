"""nerfstudio scenes: transforms.json + images + objects.json sidecar -> Clip."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from nerflocbench.data_specs import spec_path
from nerflocbench.io import ClipFormatError, read_clip, read_nerfstudio

W, H = 64, 48
FX, FY, CX, CY = 60.0, 61.0, 32.5, 23.75


def _gl_pose(yaw=0.0, t=(0.0, 0.0, 0.0)):
    """OpenGL camera-to-world: rotation about world y by ``yaw``, then translation ``t``."""
    c, s = np.cos(yaw), np.sin(yaw)
    m = np.eye(4)
    m[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    m[:3, 3] = t
    return m


POSES = [_gl_pose(), _gl_pose(t=(0.1, 0.05, 0.0)), _gl_pose(yaw=0.2, t=(-0.3, 0.0, 0.1))]
BOX = dict(id=7, category="laptop", rotation=[[1, 0, 0], [0, 1, 0], [0, 0, 1]],
           translation=[0.0, 0.0, -2.0], scale=[0.4, 0.2, 0.6])


def _expected_pixels(pose_gl, k, points_world):
    """Pixels of world points seen by an OpenGL camera: computed here in OpenGL terms."""
    pc = (np.linalg.inv(pose_gl) @ np.c_[points_world, np.ones(len(points_world))].T).T[:, :3]
    depth = -pc[:, 2]
    u = k[0, 0] * pc[:, 0] / depth + k[0, 2]
    v = -k[1, 1] * pc[:, 1] / depth + k[1, 2]
    return np.c_[u, v], depth


def write_scene(folder: Path, objects=None, per_frame_k=True, ply=True) -> Path:
    (folder / "images").mkdir(parents=True)
    frames = []
    for i, pose in enumerate(POSES):
        img = np.zeros((H, W, 3), np.uint8)
        img[5, 7] = (0, 0, 255)  # BGR red at row 5, column 7
        img[10 + i, 20] = (255, 0, 0)  # BGR blue, moves with the frame index
        cv2.imwrite(str(folder / "images" / f"frame_{i:05d}.png"), img)
        fr = {"file_path": f"images/frame_{i:05d}.png", "transform_matrix": pose.tolist()}
        if per_frame_k and i == 2:
            fr["fl_x"] = 70.0
        frames.append(fr)
    meta = {"camera_model": "OPENCV", "fl_x": FX, "fl_y": FY, "cx": CX, "cy": CY, "w": W, "h": H,
            "frames": frames}
    if ply:
        import trimesh
        trimesh.PointCloud(np.array([[0.0, 0.0, -2.0], [0.1, 0.2, -2.5]])).export(
            str(folder / "points.ply"))
        meta["ply_file_path"] = "points.ply"
    (folder / "transforms.json").write_text(json.dumps(meta))
    (folder / "objects.json").write_text(json.dumps({"objects": objects or [BOX]}))
    return folder


def test_read_scene_projects_boxes_where_put(tmp_path):
    scene = write_scene(tmp_path / "scene")
    clip = read_clip(scene)  # detected by its transforms.json
    assert clip.source_format == "nerfstudio" and clip.num_frames == 3
    assert (clip.width, clip.height) == (W, H)
    k = np.array([[FX, 0, CX], [0, FY, CY], [0, 0, 1]])
    assert np.allclose(clip.intrinsics[0], k)
    assert clip.intrinsics[2, 0, 0] == 70.0 and clip.intrinsics[2, 1, 1] == FY
    assert np.allclose(clip.cam_to_world[1], POSES[1] @ np.diag([1, -1, -1, 1]))
    ob = clip.object(7)
    assert ob.category == "laptop" and np.allclose(ob.scale, BOX["scale"])
    # frame 0: camera at the origin looking down -z: the box centre is on the principal point
    assert np.allclose(clip.keypoints_2d(0, 7)[0], [CX, CY])
    # corner 1 (-,-,-) of the box at (-0.2, -0.1, -2.3): left of and below the centre
    u1 = CX + FX * -0.2 / 2.3
    v1 = CY + FY * 0.1 / 2.3
    assert np.allclose(clip.keypoints_2d(0, 7)[1], [u1, v1])
    unit = np.array([[0, 0, 0]] + [[(k_ >> 2 & 1) - .5, (k_ >> 1 & 1) - .5, (k_ & 1) - .5]
                                   for k_ in range(8)])
    world = unit * BOX["scale"] + BOX["translation"]
    for i, pose in enumerate(POSES):
        px, depth = _expected_pixels(pose, clip.intrinsics[i], world)
        assert np.allclose(clip.keypoints_2d(i, 7), px, atol=1e-9)
        assert np.allclose(clip.keypoints_3d(i, 7)[:, 2], depth)
        inside = (depth[1:] > 0) & (px[1:, 0] >= 0) & (px[1:, 0] <= W) & (px[1:, 1] >= 0) & \
            (px[1:, 1] <= H)
        assert clip.visibility(i, 7) == pytest.approx(inside.mean())
    assert clip.visibility(0, 7) == 1.0
    # frames: lazy, RGB
    f = clip.frame(2)
    assert f.shape == (H, W, 3) and f.dtype == np.uint8
    assert f[5, 7].tolist() == [255, 0, 0] and f[12, 20].tolist() == [0, 0, 255]
    assert len(list(clip.iter_frames())) == 3
    assert np.allclose(clip.points_world, [[0.0, 0.0, -2.0], [0.1, 0.2, -2.5]])


@pytest.mark.parametrize("bad, match", [
    ({"category": "laptop", "rotation": BOX["rotation"], "translation": [0, 0, 0],
      "scale": [1, 1, 1]}, r"objects\[0\]: missing key 'id'"),
    (dict(BOX, rotation=[[1, 0, 0], [0, 1, 0]]), r"objects\[0\]\.rotation: expected 3 items, got 2"),
    (dict(BOX, scale=[0.4, -0.2, 0.6]), r"objects\[0\]\.scale\[1\]"),
    (dict(BOX, id="7"), r"objects\[0\]\.id: expected integer"),
    (dict(BOX, translation=[0, 0, "x"]), r"objects\[0\]\.translation\[2\]: expected number"),
])
def test_objects_json_is_validated(tmp_path, bad, match):
    scene = write_scene(tmp_path / "s", objects=[bad], ply=False)
    with pytest.raises(ClipFormatError, match=match):
        read_nerfstudio(scene)


def test_schema_file_lists_the_required_keys():
    schema = json.loads(spec_path("nerfstudio_objects.schema.json").read_text())
    item = schema["properties"]["objects"]["items"]
    assert set(item["required"]) == {"id", "category", "rotation", "translation", "scale"}


def test_malformed_scenes(tmp_path):
    scene = write_scene(tmp_path / "s", ply=False)
    meta = json.loads((scene / "transforms.json").read_text())
    (scene / "objects.json").write_text("{\"objects\": 3}")
    with pytest.raises(ClipFormatError, match="expected array"):
        read_nerfstudio(scene)
    (scene / "objects.json").unlink()
    assert read_nerfstudio(scene).objects == []  # the sidecar is optional
    (scene / "transforms.json").write_text("{not json")
    with pytest.raises(ClipFormatError, match="not valid JSON"):
        read_nerfstudio(scene)
    bad = json.loads(json.dumps(meta))
    bad["frames"][1]["transform_matrix"] = bad["frames"][1]["transform_matrix"][:3]
    (scene / "transforms.json").write_text(json.dumps(bad))
    with pytest.raises(ClipFormatError, match=r"frames\[1\] transform_matrix"):
        read_nerfstudio(scene)
    bad = json.loads(json.dumps(meta))
    del bad["fl_y"]
    (scene / "transforms.json").write_text(json.dumps(bad))
    with pytest.raises(ClipFormatError, match="fl_y"):
        read_nerfstudio(scene)
    bad = json.loads(json.dumps(meta))
    bad["frames"][0]["file_path"] = "images/nope.png"
    (scene / "transforms.json").write_text(json.dumps(bad))
    with pytest.raises(ClipFormatError, match="does not exist"):
        read_nerfstudio(scene, strict=True)  # a missing image is skipped unless strict
    (scene / "transforms.json").write_text(json.dumps(meta))
    cv2.imwrite(str(scene / "images" / "frame_00001.png"), np.zeros((10, 10, 3), np.uint8))
    clip = read_nerfstudio(scene)
    with pytest.raises(ClipFormatError, match="10x10"):
        clip.frame(1)
    (scene / "images" / "frame_00001.png").write_bytes(b"garbage")
    with pytest.raises(ClipFormatError, match="cannot decode"):
        clip.frame(1)



# ------------------------------------------------------------- transforms.json variants
W2, H2 = 120, 90
K2 = np.array([[90.0, 0.0, 60.0], [0.0, 90.0, 45.0], [0.0, 0.0, 1.0]])  # pixel centres at +0.5
DOTS = np.array([[x, y] for y in (15.0, 30.0, 45.0, 60.0, 75.0)
                 for x in (20.0, 40.0, 60.0, 80.0, 100.0)])  # ideal dot centres, pixels
SIGMA = 1.2


def _distort_normalized(xy, model, dist):
    """OpenCV's forward distortion of normalized (..., 2) points (written out here, not cv2)."""
    x, y = xy[..., 0], xy[..., 1]
    if model == "OPENCV_FISHEYE":
        k1, k2, k3, k4 = dist
        r = np.hypot(x, y)
        th = np.arctan(r)
        thd = th * (1 + k1 * th ** 2 + k2 * th ** 4 + k3 * th ** 6 + k4 * th ** 8)
        s = np.where(r > 1e-12, thd / np.maximum(r, 1e-12), 1.0)
        return np.stack([x * s, y * s], -1)
    k1, k2, p1, p2, k3 = dist
    r2 = x * x + y * y
    rad = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
    return np.stack([x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                     y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y], -1)


def _undistort_normalized(xyd, model, dist):
    """Inverse of :func:`_distort_normalized` by fixed-point iteration (checked)."""
    xy = xyd.copy()
    for _ in range(200):
        xy = xy + (xyd - _distort_normalized(xy, model, dist))
    assert np.abs(_distort_normalized(xy, model, dist) - xyd).max() < 1e-10
    return xy


def _dots(at, points=DOTS):
    """Gaussian dots (peak 255) at ``points`` (P, 2) pixels, evaluated at ``at`` (H, W, 2)."""
    d2 = ((at[:, :, None, :] - points[None, None]) ** 2).sum(-1)
    return 255.0 * np.exp(-d2 / (2 * SIGMA ** 2)).sum(-1)


def _pixel_centres(w=W2, h=H2):
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    return np.stack([u, v], -1)


def _distorted_dots(k, model, dist, points=DOTS):
    """(H2, W2, 3) uint8 BGR: the ideal image of dots at ``points`` as a camera (``k``) with
    this distortion sees it: each distorted pixel shows the ideal image at its undistorted
    position (an exact render, no resampling)."""
    pc = _pixel_centres()
    xyd = (pc - k[:2, 2]) / [k[0, 0], k[1, 1]]
    ideal = _undistort_normalized(xyd, model, dist) * [k[0, 0], k[1, 1]] + k[:2, 2]
    img = np.clip(np.round(_dots(ideal, points)), 0, 255).astype(np.uint8)
    return np.repeat(img[:, :, None], 3, axis=2)


def _centroids(img, points, half=5):
    """Intensity-weighted centroid (pixels, centres at +0.5) of channel 0 around each point."""
    out = []
    for x, y in points:
        j0, i0 = int(x) - half, int(y) - half
        win = img[i0:i0 + 2 * half + 1, j0:j0 + 2 * half + 1, 0].astype(np.float64)
        jj, ii = np.meshgrid(np.arange(j0, j0 + win.shape[1]) + 0.5,
                             np.arange(i0, i0 + win.shape[0]) + 0.5)
        out.append([(win * jj).sum() / win.sum(), (win * ii).sum() / win.sum()])
    return np.array(out)


def _write(folder: Path, meta: dict, images: dict, name="transforms.json") -> Path:
    """Write ``images`` (relative path -> BGR(A) array) and ``meta`` into ``folder``."""
    for rel, img in images.items():
        (folder / rel).parent.mkdir(parents=True, exist_ok=True)
        assert cv2.imwrite(str(folder / rel), img)
    (folder / name).write_text(json.dumps(meta))
    return folder


def _frames(n, fmt="images/f{:03d}.png", **per):
    return [dict({"file_path": fmt.format(i), "transform_matrix": POSES[i % 3].tolist()},
                 **per) for i in range(n)]


DISTORTIONS = {
    "nerfstudio OPENCV": ({"camera_model": "OPENCV", "k1": -0.3, "k2": 0.08, "p1": 0.002,
                           "p2": -0.001}, "OPENCV", (-0.3, 0.08, 0.002, -0.001, 0.0)),
    "instant-ngp k1 k2 p1 p2": ({"k1": -0.3, "k2": 0.08, "p1": 0.002, "p2": -0.001,
                                 "camera_angle_x": 1.0, "is_fisheye": False, "aabb_scale": 4},
                                "OPENCV", (-0.3, 0.08, 0.002, -0.001, 0.0)),
    "nerfstudio OPENCV_FISHEYE": ({"camera_model": "OPENCV_FISHEYE", "k1": 0.05, "k2": 0.01,
                                   "k3": -0.004, "k4": 0.001}, "OPENCV_FISHEYE",
                                  (0.05, 0.01, -0.004, 0.001)),
    "instant-ngp is_fisheye": ({"is_fisheye": True, "k1": 0.05, "k2": 0.01, "k3": -0.004,
                                "k4": 0.001}, "OPENCV_FISHEYE", (0.05, 0.01, -0.004, 0.001)),
}


@pytest.mark.parametrize("variant", list(DISTORTIONS))
def test_distorted_frames_are_undistorted_on_read(tmp_path, variant):
    keys, model, dist = DISTORTIONS[variant]
    raw = _distorted_dots(K2, model, dist)
    # the distortion moves the outer dots by pixels: reading it raw would be off
    assert np.abs(_centroids(raw, DOTS) - DOTS).max() > 2.0
    meta = dict({"fl_x": 90.0, "fl_y": 90.0, "cx": 60.0, "cy": 45.0, "w": W2, "h": H2,
                 "frames": _frames(2)}, **keys)
    scene = _write(tmp_path / "s", meta, {"images/f000.png": raw, "images/f001.png": raw})
    clip = read_nerfstudio(scene)
    assert np.allclose(clip.intrinsics, K2)  # the undistorted frames keep the original K
    frame = clip.frame(0)
    assert frame.shape == (H2, W2, 3) and frame.dtype == np.uint8
    # the dots are back where the ideal render has them
    assert np.abs(_centroids(frame, DOTS) - DOTS).max() < 0.5
    ideal = _dots(_pixel_centres())
    assert np.abs(frame[:, :, 0] - ideal).mean() < 2.0
    # exactly OpenCV's own undistortion (OpenCV's pixel centres are integers: K shifted by 0.5)
    kcv = K2 - [[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]]
    rgb = raw[:, :, ::-1]
    want = cv2.fisheye.undistortImage(rgb, kcv, np.array(dist), Knew=kcv) \
        if model == "OPENCV_FISHEYE" else cv2.undistort(rgb, kcv, np.array(dist), None, kcv)
    assert np.array_equal(frame, want)
    info = clip.source_info
    assert info["camera_models"] == [model] and info["undistorted_frames"] == 2
    assert info["new_intrinsics"] == "original"


def test_undistortion_onto_chosen_intrinsics(tmp_path):
    keys, model, dist = DISTORTIONS["nerfstudio OPENCV"]
    raw = _distorted_dots(K2, model, dist)
    meta = dict({"fl_x": 90.0, "fl_y": 90.0, "cx": 60.0, "cy": 45.0, "w": W2, "h": H2,
                 "frames": _frames(1)}, **keys)
    scene = _write(tmp_path / "s", meta, {"images/f000.png": raw})
    k_new = np.array([[70.0, 0.0, 58.0], [0.0, 72.0, 46.0], [0.0, 0.0, 1.0]])
    clip = read_nerfstudio(scene, new_intrinsics=k_new)
    assert np.allclose(clip.intrinsics[0], k_new)
    want = (DOTS - K2[:2, 2]) / 90.0 * [70.0, 72.0] + k_new[:2, 2]
    assert np.abs(_centroids(clip.frame(0), want) - want).max() < 0.5
    assert clip.source_info["new_intrinsics"] == "given"
    from nerflocbench.errors import NerfLocBenchError
    with pytest.raises(NerfLocBenchError, match="new_intrinsics"):
        read_nerfstudio(scene, new_intrinsics=np.eye(2))


def test_per_frame_intrinsics_and_distortion(tmp_path):
    """Polycam-style per-frame cameras: each frame its own K and distortion, none on top."""
    d0 = (-0.3, 0.08, 0.002, -0.001, 0.0)
    d1 = (-0.15, 0.0, 0.0, 0.0, 0.02)
    k1 = np.array([[80.0, 0.0, 60.0], [0.0, 80.0, 45.0], [0.0, 0.0, 1.0]])
    angle = 2 * np.arctan(0.5 * W2 / 80.0)
    frames = _frames(2)
    frames[0].update(fl_x=90.0, fl_y=90.0, cx=60.0, cy=45.0, w=W2, h=H2, k1=d0[0], k2=d0[1],
                     p1=d0[2], p2=d0[3])
    frames[1].update(camera_angle_x=angle, k1=d1[0], k3=d1[4])  # w, h, cx, cy: defaults
    dots1 = (DOTS - K2[:2, 2]) / 90.0 * 80.0 + k1[:2, 2]
    img1 = _distorted_dots(k1, "OPENCV", d1, dots1)
    scene = _write(tmp_path / "s", {"camera_model": "OPENCV", "frames": frames},
                   {"images/f000.png": _distorted_dots(K2, "OPENCV", d0),
                    "images/f001.png": img1})
    clip = read_nerfstudio(scene)
    assert np.allclose(clip.intrinsics[0], K2) and np.allclose(clip.intrinsics[1], k1)
    assert np.abs(_centroids(clip.frame(0), DOTS) - DOTS).max() < 0.5
    assert np.abs(_centroids(clip.frame(1), dots1) - dots1).max() < 0.5
    assert clip.source_info["intrinsics_from"] == ["camera_angle", "fl"]


def test_camera_angle_x_only_blender_style(tmp_path):
    """Blender synthetic: camera_angle_x alone, no w/h/cx/cy, file_path without extension."""
    w, h, angle = 64, 48, 0.6911112070083618
    img = np.zeros((h, w, 3), np.uint8)
    img[3, 4] = (0, 0, 255)
    frames = [{"file_path": f"./train/r_{i}", "rotation": 0.012566370614359171,
               "transform_matrix": POSES[i].tolist()} for i in range(3)]
    scene = _write(tmp_path / "lego", {"camera_angle_x": angle, "frames": frames},
                   {f"train/r_{i}.png": img for i in range(3)})
    clip = read_nerfstudio(scene)
    f = 0.5 * w / np.tan(0.5 * angle)
    assert (clip.width, clip.height) == (w, h) and clip.num_frames == 3
    assert np.allclose(clip.intrinsics, [[f, 0, 32.0], [0, f, 24.0], [0, 0, 1]])
    assert clip.frame(1)[3, 4].tolist() == [255, 0, 0]
    assert clip.source_info["intrinsics_from"] == ["camera_angle"]
    assert clip.source_info["size_from"] == "image"
    # camera_angle_y gives fl_y from h
    meta = {"camera_angle_x": angle, "camera_angle_y": 0.5, "frames": frames}
    (scene / "transforms.json").write_text(json.dumps(meta))
    clip = read_nerfstudio(scene)
    assert np.isclose(clip.intrinsics[0, 1, 1], 0.5 * h / np.tan(0.25))
    assert np.isclose(clip.intrinsics[0, 0, 0], f)


def test_blender_split_files(tmp_path):
    img = np.full((8, 10, 3), 9, np.uint8)
    folder = tmp_path / "chair"
    for split, n in (("train", 2), ("test", 1)):
        frames = [{"file_path": f"./{split}/r_{i}", "transform_matrix": POSES[i].tolist()}
                  for i in range(n)]
        _write(folder, {"camera_angle_x": 0.8 if split == "train" else 0.9, "frames": frames},
               {f"{split}/r_{i}.png": img for i in range(n)}, name=f"transforms_{split}.json")
    clip = read_nerfstudio(folder)  # no transforms.json: the splits, concatenated
    assert clip.num_frames == 3 and clip.clip_id == "chair"
    assert np.isclose(clip.intrinsics[2, 0, 0], 5 / np.tan(0.45))
    assert np.isclose(clip.intrinsics[0, 0, 0], 5 / np.tan(0.4))
    one = read_nerfstudio(folder / "transforms_test.json")
    assert one.num_frames == 1 and one.clip_id == "chair_test"


def test_missing_images_are_skipped_with_one_warning(tmp_path):
    img = np.zeros((H, W, 3), np.uint8)
    meta = {"fl_x": FX, "fl_y": FY, "cx": CX, "cy": CY, "w": W, "h": H, "frames": _frames(4)}
    img2 = img.copy()
    img2[1, 1] = 200
    scene = _write(tmp_path / "s", meta, {"images/f000.png": img, "images/f002.png": img2})
    with pytest.warns(UserWarning) as record:
        clip = read_nerfstudio(scene)
    assert len(record) == 1
    assert "2 of 4 frames have no image file" in str(record[0].message)
    assert "skipped" in str(record[0].message)
    assert clip.num_frames == 2 and clip.timestamps.tolist() == [0.0, 2.0]
    assert np.allclose(clip.cam_to_world[1], POSES[2] @ np.diag([1, -1, -1, 1]))
    assert clip.frame(1)[1, 1].tolist() == [200, 200, 200]
    assert clip.source_info["skipped_missing"] == [1, 3]
    assert clip.source_info["frame_indices"] == [0, 2]
    with pytest.raises(ClipFormatError, match=r"2 of 4 frames have no image file \(first: "
                                              r"frames\[1\]"):
        read_nerfstudio(scene, strict=True)
    (scene / "images" / "f000.png").unlink()
    (scene / "images" / "f002.png").unlink()
    with pytest.raises(ClipFormatError, match="no frame left"):
        read_nerfstudio(scene)


def test_rgba_composited_on_background_exactly(tmp_path):
    rng = np.random.default_rng(0)
    bgra = rng.integers(0, 256, size=(H, W, 4), dtype=np.uint8)
    bgra[0, :, 3] = 0
    bgra[1, :, 3] = 255
    scene = _write(tmp_path / "s", {"camera_angle_x": 0.7, "frames": _frames(1)},
                   {"images/f000.png": bgra})
    rgb, a = bgra[:, :, 2::-1].astype(np.float64), bgra[:, :, 3:].astype(np.float64)
    for background, want_bg in ((None, (255, 255, 255)), ((10, 20, 30), (10, 20, 30)),
                                ("black", (0, 0, 0))):
        kw = {} if background is None else {"background": background}
        clip = read_nerfstudio(scene, **kw)
        want = np.round((rgb * a + np.array(want_bg) * (255 - a)) / 255).astype(np.uint8)
        frame = clip.frame(0)
        assert frame.dtype == np.uint8 and np.array_equal(frame, want)
        assert frame[0].tolist() == [list(want_bg)] * W
        assert np.array_equal(frame[1], bgra[1, :, 2::-1])
        assert clip.source_info["alpha"] is True
        assert clip.source_info["background_rgb"] == list(want_bg)
    from nerflocbench.errors import NerfLocBenchError
    with pytest.raises(NerfLocBenchError, match="background"):
        read_nerfstudio(scene, background=(0.5, 0.5, 0.5))


def test_bounds_from_cameras_and_aabb_scale_reported(tmp_path):
    from nerflocbench.nerf.bounds import scene_bounds
    img = np.zeros((H, W, 3), np.uint8)
    meta = {"fl_x": FX, "fl_y": FY, "w": W, "h": H, "aabb_scale": 16, "scale": 0.33,
            "offset": [0.5, 0.5, 0.5], "frames": _frames(3)}
    scene = _write(tmp_path / "s", meta, {f"images/f{i:03d}.png": img for i in range(3)})
    clip = read_nerfstudio(scene)
    info = clip.source_info
    assert info["aabb_scale"] == 16 and info["scale"] == 0.33 and info["offset"] == [0.5] * 3
    assert info["bounds_from"] == "cameras" and clip.points_world.shape == (0, 3)
    # reported, not applied: the poses stay in the file's world frame
    assert np.allclose(clip.cam_to_world[2], POSES[2] @ np.diag([1, -1, -1, 1]))
    lo, hi = scene_bounds(clip)
    assert np.all(np.isfinite(lo)) and np.all(hi > lo)
    assert np.allclose(clip.intrinsics[0, :2, 2], [W / 2, H / 2])  # cx, cy: the image centre
    with_points = read_nerfstudio(write_scene(tmp_path / "p"))
    assert with_points.source_info["bounds_from"] == "points"


@pytest.mark.parametrize("keys, match", [
    ({"camera_model": "EQUIRECTANGULAR"}, "camera_model 'EQUIRECTANGULAR' is not supported"),
    ({"camera_model": "OPENCV", "k4": 0.1}, "k4 = 0.1"),
    ({"camera_model": "PINHOLE", "k1": 0.1}, "PINHOLE has no distortion"),
    ({"camera_model": "OPENCV_FISHEYE", "p1": 0.01}, "only k1..k4"),
    ({"camera_angle_x": 4.0, "fl_x": None}, "not in \\(0, pi\\)"),
])
def test_unsupported_cameras_are_one_line_errors(tmp_path, keys, match):
    img = np.zeros((H, W, 3), np.uint8)
    meta = {"fl_x": FX, "fl_y": FY, "w": W, "h": H, "frames": _frames(1)}
    meta.update(keys)
    meta = {k: v for k, v in meta.items() if v is not None}
    if "camera_angle_x" in keys:
        del meta["fl_y"]
    scene = _write(tmp_path / "s", meta, {"images/f000.png": img})
    with pytest.raises(ClipFormatError, match=match) as err:
        read_nerfstudio(scene)
    assert "\n" not in str(err.value)


def test_read_clip_takes_split_only_folders_and_reader_options(tmp_path):
    from nerflocbench.io import read_clip
    img = np.full((8, 10, 3), 9, np.uint8)
    folder = tmp_path / "lego"
    frames = [{"file_path": f"./train/r_{i}", "transform_matrix": POSES[i].tolist()}
              for i in range(2)]
    _write(folder, {"camera_angle_x": 0.8, "frames": frames + [
        {"file_path": "./train/missing", "transform_matrix": POSES[2].tolist()}]},
        {f"train/r_{i}.png": img for i in range(2)}, name="transforms_train.json")
    with pytest.warns(UserWarning, match="1 of 3 frames"):
        assert read_clip(folder).num_frames == 2        # no transforms.json: the split files
    with pytest.raises(ClipFormatError, match="no image file"):
        read_clip(folder, strict=True)
    objectron_like = tmp_path / "clip"
    objectron_like.mkdir()
    with pytest.raises(ClipFormatError, match="only apply to nerfstudio"):
        read_clip(objectron_like, strict=True)


def test_fit_cli_strict_background_and_report(tmp_path, monkeypatch):
    """``fit --strict`` refuses a scene with a missing image in one line; ``--background``
    reaches the reader, and metrics.json records what the reader reported."""
    import json

    from click.testing import CliRunner

    from nerflocbench.cli import main
    rng = np.random.default_rng(1)
    bgra = rng.integers(0, 256, size=(H, W, 4), dtype=np.uint8)
    scene = _write(tmp_path / "s", {"camera_angle_x": 0.7, "frames": _frames(4)},
                   {f"images/f00{i}.png": bgra for i in range(3)})
    out = tmp_path / "fit"
    res = CliRunner().invoke(main, ["fit", str(scene), "--strict", "--out", str(out)])
    assert res.exit_code == 1 and "no image file" in res.output and not out.exists()
    res = CliRunner().invoke(main, ["fit", str(scene), "--background", "1,2,300", "--out",
                                    str(out)])
    assert res.exit_code == 2 and "--background" in res.output
    seen = {}

    def fake_fit(clip, preset, **kw):   # the reader's options, without a real NeRF fit
        seen["bg"] = clip.source_info["background_rgb"]
        raise SystemExit(0)
    monkeypatch.setattr("nerflocbench.nerf.fit.fit_clip", fake_fit)
    with pytest.warns(UserWarning):
        CliRunner().invoke(main, ["fit", str(scene), "--background", "10,20,30",
                                  "--out", str(out)])
    assert seen["bg"] == [10, 20, 30]
    from nerflocbench.nerf.fit import FitResult, write_fit_report
    from nerflocbench.io import read_clip
    with pytest.warns(UserWarning):
        clip = read_clip(scene, background="black")
    result = FitResult(field=None, metrics={"train_size": [4, 4], "psnr_heldout": 1.0},
                       bounds=None, heldout_indices=[])
    monkeypatch.setattr("nerflocbench.nerf.fit.render_image",
                        lambda *a, **k: {"color": np.zeros((4, 4, 3))})
    write_fit_report(result, clip, tmp_path / "rep")
    doc = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    assert doc["source"]["background_rgb"] == [0, 0, 0]
    assert doc["source"]["skipped_missing"] == [3]


def test_a_scene_says_whether_its_poses_are_exact(tmp_path):
    """transforms.json's poses_exact (the toolkit's key) turns pose refinement off under
    pose_refine "auto" (and the held-out protocol to raw); absent, the poses are estimates."""
    from nerflocbench.errors import NerfLocBenchError
    from nerflocbench.io.clip import ClipFormatError
    from nerflocbench.nerf.pose_refine import poses_known_exact, refines_poses
    img = np.zeros((H, W, 3), np.uint8)
    images = {f"images/f{i:03d}.png": img for i in range(2)}
    base = {"fl_x": FX, "fl_y": FY, "w": W, "h": H, "frames": _frames(2)}
    estimated = read_nerfstudio(_write(tmp_path / "colmap", base, images))
    assert estimated.source_info["poses_exact"] is False
    assert not poses_known_exact(estimated) and refines_poses("auto", estimated)
    exact = read_nerfstudio(_write(tmp_path / "rendered", {**base, "poses_exact": True},
                                   images))
    assert exact.source_info["poses_exact"] is True
    assert poses_known_exact(exact) and not refines_poses("auto", exact)
    assert refines_poses(True, exact)                   # asked for explicitly: refined
    said_no = read_nerfstudio(_write(tmp_path / "no", {**base, "poses_exact": False}, images))
    assert not poses_known_exact(said_no)
    with pytest.raises(ClipFormatError, match="poses_exact"):
        read_nerfstudio(_write(tmp_path / "bad", {**base, "poses_exact": "yes"}, images))
    assert issubclass(ClipFormatError, NerfLocBenchError)
