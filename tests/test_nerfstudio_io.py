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
        read_nerfstudio(scene)
    (scene / "transforms.json").write_text(json.dumps(meta))
    cv2.imwrite(str(scene / "images" / "frame_00001.png"), np.zeros((10, 10, 3), np.uint8))
    clip = read_nerfstudio(scene)
    with pytest.raises(ClipFormatError, match="10x10"):
        clip.frame(1)
    (scene / "images" / "frame_00001.png").write_bytes(b"garbage")
    with pytest.raises(ClipFormatError, match="cannot decode"):
        clip.frame(1)
