"""Objectron reading and writing: conventions on the shared sample, wire-format tolerance, checks,
layouts, the writer's round trip, and the generated protobuf modules."""

from __future__ import annotations

import ast
import re
import json
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest

from nerflocbench.geometry.cameras import (ARKIT_TO_OPENCV, portrait_intrinsics,
                                           project, world_to_camera)
from nerflocbench.io import (OBJECTRON_CLASSES, Clip, ClipFormatError, ClipObject, read_clip,
                             read_clips, write_objectron_clip)
from nerflocbench.io.clip import FrameAnnotation, frames_from_arrays
from nerflocbench.io.objectron import projection_matrix

from conftest import SHARED_DATA

REPO = Path(__file__).resolve().parents[1]
SAMPLE = SHARED_DATA / "pbdata_sample"

UNIT = np.array([[0.0, 0.0, 0.0]] + [[(k >> 2 & 1) - 0.5, (k >> 1 & 1) - 0.5, (k & 1) - 0.5]
                                     for k in range(8)])


def box_kp(rot, trans, scale):
    """(9, 3) world keypoints, computed here independently of the library."""
    return (UNIT * np.asarray(scale)) @ np.asarray(rot).T + np.asarray(trans)


@pytest.fixture(scope="module")
def sample():
    return read_clip(SAMPLE, video=False)


@pytest.fixture(scope="module")
def gt():
    return json.loads((SAMPLE / "ground_truth.json").read_text())


# ------------------------------------------------------------------------ conventions (sample)
def test_sample_keypoints_project_within_half_pixel(sample, gt):
    assert sample.num_frames == gt["num_frames"] == 12
    assert (sample.width, sample.height) == tuple(gt["portrait_video_size_wh"]) == (1440, 1920)
    assert len(sample.objects) == 1
    ob = sample.objects[0]
    kw = box_kp(ob.rotation, ob.translation, ob.scale)
    worst_3d = worst_world = 0.0
    for i in range(sample.num_frames):
        for oid in sample.annotations[i]:
            k2 = sample.keypoints_2d(i, oid)
            assert k2.shape == (9, 2) and sample.keypoints_3d(i, oid).shape == (9, 3)
            worst_3d = max(worst_3d, np.abs(project(sample.keypoints_3d(i, oid),
                                                    sample.intrinsics[i]) - k2).max())
            kc = world_to_camera(kw, sample.cam_to_world[i])
            assert np.all(kc[:, 2] > 0)
            worst_world = max(worst_world, np.abs(project(kc, sample.intrinsics[i]) - k2).max())
    assert worst_3d < 0.5
    assert worst_world < 0.5


def test_sample_matches_ground_truth(sample, gt):
    k_l = np.array(gt["intrinsics_landscape"])
    h_l = gt["image_resolution_landscape"][1]
    k_p = np.array([[k_l[1, 1], 0, h_l - k_l[1, 2]], [0, k_l[0, 0], k_l[0, 2]], [0, 0, 1]])
    assert np.allclose(sample.intrinsics, k_p, atol=1e-3)
    for i, f in enumerate(gt["frames"]):
        assert f["frame_id"] == i
        assert np.allclose(sample.cam_to_world[i], np.array(f["camera_to_world"]) @ ARKIT_TO_OPENCV,
                           atol=1e-6)
        assert sample.timestamps[i] == pytest.approx(f["ar_timestamp"], abs=1e-9)
        p3 = np.array(f["point_3d"])  # ARKit camera axes
        cv = np.stack([p3[:, 1], p3[:, 0], -p3[:, 2]], axis=1)
        assert np.allclose(sample.keypoints_3d(i, 0), cv, atol=1e-6)
        p2 = np.array(f["point_2d"])
        assert np.allclose(sample.keypoints_2d(i, 0), p2[:, :2] * [1440, 1920], atol=1e-3)
        assert np.allclose(p2[:, 2], p3[:, 2] * -1, atol=1e-6)  # depth = -z
    ob = sample.objects[0]
    assert ob.category == gt["object"]["category"] == "cup"
    assert np.allclose(ob.rotation, gt["object"]["rotation"], atol=1e-6)
    assert np.linalg.det(ob.rotation) == pytest.approx(1.0, abs=1e-9)
    assert np.allclose(ob.rotation @ ob.rotation.T, np.eye(3), atol=1e-12)
    assert np.allclose(ob.translation, gt["object"]["translation"], atol=1e-6)
    assert np.allclose(ob.scale, gt["object"]["scale"], atol=1e-6)
    assert np.allclose(box_kp(ob.rotation, ob.translation, ob.scale),
                       gt["object"]["vertices_world"], atol=1e-6)
    # raw feature points: 28 unique identifiers, same points as the ground truth
    assert np.allclose(sample.points_world, gt["point_cloud_world"], atol=1e-6)
    assert sample.plane_transforms.shape == (1, 4, 4)
    assert np.allclose(sample.plane_transforms[0, 3], [0, 0, 0, 1])


def test_cx_cy_swap_shortcut_is_detectably_wrong(sample, gt):
    """The common cx' = cy shortcut misplaces the keypoints by |H_l - 2 cy| = 12.2 px."""
    k_l = np.array(gt["intrinsics_landscape"])
    short = sample.intrinsics[0].copy()
    short[0, 2] = k_l[1, 2]  # cx' = cy instead of H_l - cy
    err = np.abs(project(sample.keypoints_3d(0, 0), short)[:, 0]
                 - sample.keypoints_2d(0, 0)[:, 0])
    assert err.min() == pytest.approx(12.2, abs=0.05)


def test_projection_matrix_route_gives_the_same_pixels(sample, gt):
    p = np.array(gt["projection_matrix"])
    k_l = np.array(gt["intrinsics_landscape"])
    assert np.allclose(projection_matrix(k_l, 1920, 1440), p, atol=1e-9)
    for i, f in enumerate(gt["frames"]):
        view = np.linalg.inv(np.array(f["camera_to_world"]))
        xw = np.c_[np.array(gt["object"]["vertices_world"]), np.ones(9)]
        clip4 = xw @ (p @ view).T
        ndc = clip4[:, :3] / clip4[:, 3:]
        u = (1 + ndc[:, 1]) / 2 * 1440
        v = (1 + ndc[:, 0]) / 2 * 1920
        assert np.abs(np.c_[u, v] - sample.keypoints_2d(i, 0)).max() < 0.5


def test_objectron_classes():
    assert OBJECTRON_CLASSES == ("bike", "book", "bottle", "camera", "cereal_box", "chair", "cup",
                                 "laptop", "shoe")


# ---------------------------------------------------------------------- hand-built wire bytes
def _varint(n: int) -> bytes:
    n &= (1 << 64) - 1
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _tag(field: int, wt: int) -> bytes:
    return _varint(field << 3 | wt)


def f_varint(field, n):
    return _tag(field, 0) + _varint(n)


def f_double(field, x):
    return _tag(field, 1) + struct.pack("<d", x)


def f_float(field, x):
    return _tag(field, 5) + struct.pack("<f", x)


def f_len(field, payload: bytes):
    return _tag(field, 2) + _varint(len(payload)) + payload


def floats(field, values, packed: bool):
    if packed:
        return f_len(field, struct.pack(f"<{len(values)}f", *values))
    return b"".join(f_float(field, v) for v in values)


UNKNOWN = f_varint(77, 12345) + f_len(78, b"\x01\x02\x03") + f_double(79, 1.5) + \
    _tag(80, 5) + b"\0\0\0\0"


def hand_camera(transform, k_land, packed=True, w=1920, h=1440, unknown=False):
    b = f_varint(1, 3) + floats(3, list(transform.ravel()), packed) + f_varint(5, w) + \
        f_varint(6, h) + floats(7, list(k_land.ravel()), packed)
    return b + (UNKNOWN if unknown else b"")


def hand_arframe(ts, cam: bytes, points=(), ids=(), plane=None, plane_packed=False, unknown=False):
    b = f_double(1, ts) + f_len(4, cam)
    if plane is not None:
        b += f_len(7, f_len(1, b"p0") + floats(2, list(plane.ravel()), plane_packed) +
                   f_varint(3, 1))
    if len(points):
        pc = f_varint(1, len(points)) + b"".join(
            f_len(2, f_float(1, p[0]) + f_float(2, p[1]) + f_float(3, p[2])) for p in points)
        if len(ids):
            pc += f_len(3, b"".join(_varint(int(i)) for i in ids))
        b += f_len(8, pc)
    return b + (UNKNOWN if unknown else b"")


def frame_geometry(frames: list[bytes]) -> bytes:
    return b"".join(struct.pack("<I", len(f)) + f for f in frames)


def hand_object(oid, category, rot, trans, scale, packed):
    b = b""
    if oid:  # proto3: 0 stays off the wire
        b += f_varint(1, oid)
    if category:
        b += f_len(2, category.encode())
    b += f_varint(3, 1) + floats(4, list(rot.ravel()), packed) + \
        floats(5, list(trans), packed) + floats(6, list(scale), packed)
    return b


def hand_keypoint(kid, p3, p2, depth, unknown=False):
    b = (f_varint(1, kid) if kid else b"")
    b += f_len(2, b"".join(f_float(j + 1, v) for j, v in enumerate(p3) if v != 0))
    b += f_len(3, b"".join(f_float(j + 1, v) for j, v in enumerate([p2[0], p2[1], depth])
                           if v != 0))
    return b + (UNKNOWN if unknown else b"")


def _look_at(eye, target):
    """OpenCV camera-to-world (4, 4) at ``eye`` looking at ``target``, world +y up."""
    f = np.asarray(target, float) - eye
    f /= np.linalg.norm(f)
    r = np.cross(f, [0.0, 1.0, 0.0])
    r /= np.linalg.norm(r)
    d = np.cross(f, r)
    m = np.eye(4)
    m[:3, :3] = np.stack([r, d, f], axis=1)
    m[:3, 3] = eye
    return m


def build_hand_clip(folder: Path, *, packed: bool, unknown: bool, n=3, order=None):
    """Write geometry/annotation bytes by hand; return what they hold (toolkit conventions)."""
    folder.mkdir(parents=True, exist_ok=True)
    k_land = np.array([[500.0, 0, 321.5], [0, 501.0, 238.25], [0, 0, 1]])
    wl, hl = 640, 480
    rot = np.array([[np.cos(0.3), 0, np.sin(0.3)], [0, 1, 0], [-np.sin(0.3), 0, np.cos(0.3)]])
    trans, scale = np.array([0.1, -0.2, -1.0]), np.array([0.3, 0.2, 0.25])
    kw = box_kp(rot, trans, scale)
    poses, geo, fas = [], [], []
    pts = np.array([[0.0, 0.0, -1.0], [0.1, 0.2, -1.1], [0.3, -0.1, -0.9]])
    plane = np.eye(4)
    plane[:3, 3] = [0.0, -0.3, -1.0]
    kp_p = portrait_intrinsics(k_land, hl)
    for i in range(n):
        c2w = _look_at(np.array([0.3 * i - 0.3, 0.1, 0.2]), trans)
        poses.append(c2w)
        transform = c2w @ ARKIT_TO_OPENCV
        cam = hand_camera(transform, k_land, packed=packed if i != 1 else not packed, w=wl, h=hl,
                          unknown=unknown)
        geo.append(hand_arframe(1.0 + i / 30, cam, points=pts[: i + 1], ids=range(i + 1),
                                plane=plane, plane_packed=(packed and i == 2), unknown=unknown))
        view = np.linalg.inv(transform)
        kps = b""
        for kid in (order or range(9)):
            p_ark = view[:3, :3] @ kw[kid] + view[:3, 3]
            p_cv = np.array([p_ark[1], p_ark[0], -p_ark[2]])
            uv = kp_p[:2, :2] @ (p_cv[:2] / p_cv[2]) + kp_p[:2, 2]
            kps += f_len(2, hand_keypoint(kid, p_ark, (uv[0] / hl, uv[1] / wl), -p_ark[2],
                                          unknown=unknown))
        oa = kps + f_float(3, 0.75)  # object_id 0: absent (proto3 default)
        fa = (f_varint(1, i) if i else b"") + f_len(2, oa) + f_len(3, cam)
        fas.append(f_len(2, fa + (UNKNOWN if unknown else b"")))
    obj = f_len(1, hand_object(0, "cup", rot, trans, scale, packed) + (UNKNOWN if unknown else b""))
    (folder / "geometry.pbdata").write_bytes(frame_geometry(geo))
    (folder / "annotation.pbdata").write_bytes(obj + b"".join(fas) + (UNKNOWN if unknown else b""))
    return dict(k=kp_p, poses=np.array(poses), rot=rot, trans=trans, scale=scale, kw=kw,
                pts=pts, plane=plane)


@pytest.mark.parametrize("packed", [True, False])
@pytest.mark.parametrize("unknown", [False, True])
def test_hand_built_bytes_packed_unpacked_defaults_unknown(tmp_path, packed, unknown):
    want = build_hand_clip(tmp_path / "c", packed=packed, unknown=unknown, order=[3, 0, 8, 1, 2,
                                                                                 7, 4, 6, 5])
    clip = read_clip(tmp_path / "c", video=False)
    assert (clip.width, clip.height) == (480, 640)
    assert np.allclose(clip.intrinsics, want["k"], atol=1e-4)
    assert np.allclose(clip.cam_to_world, want["poses"], atol=1e-6)
    assert np.allclose(clip.timestamps, 1.0 + np.arange(3) / 30)
    ob = clip.objects[0]
    assert ob.object_id == 0 and ob.category == "cup"
    assert np.allclose(ob.rotation, want["rot"], atol=1e-6)
    assert np.allclose(ob.scale, want["scale"], atol=1e-7)
    for i in range(3):
        assert clip.visibility(i, 0) == pytest.approx(0.75)
        kc = world_to_camera(want["kw"], want["poses"][i])
        assert np.allclose(clip.keypoints_3d(i, 0), kc, atol=1e-5)  # ordered by id
        assert np.abs(project(kc, want["k"]) - clip.keypoints_2d(i, 0)).max() < 1e-2
    assert np.allclose(clip.points_world, want["pts"], atol=1e-6)  # de-duplicated by id
    assert np.allclose(clip.plane_transforms, want["plane"][None], atol=1e-7)


# ----------------------------------------------------------------------------- malformed files
def _copy_sample(tmp_path: Path) -> Path:
    d = tmp_path / "clip"
    d.mkdir()
    for name in ("geometry.pbdata", "annotation.pbdata"):
        shutil.copy(SAMPLE / name, d / name)
    return d


def _split_geometry(data: bytes) -> list[bytes]:
    out, off = [], 0
    while off < len(data):
        (n,) = struct.unpack_from("<I", data, off)
        out.append(data[off + 4:off + 4 + n])
        off += 4 + n
    return out


def test_varint_framing_is_rejected_with_a_hint(tmp_path):
    d = _copy_sample(tmp_path)
    frames = _split_geometry((d / "geometry.pbdata").read_bytes())
    (d / "geometry.pbdata").write_bytes(b"".join(_varint(len(f)) + f for f in frames))
    with pytest.raises(ClipFormatError, match="clip clip.*varint"):
        read_clip(d, video=False)


def test_missing_files_and_video(tmp_path):
    d = _copy_sample(tmp_path)
    with pytest.raises(ClipFormatError, match="missing video"):
        read_clip(d)  # video=True but there is no video.MOV
    (d / "annotation.pbdata").unlink()
    with pytest.raises(ClipFormatError, match="missing annotation"):
        read_clip(d, video=False)
    with pytest.raises(ClipFormatError, match="does not exist"):
        read_clip(tmp_path / "nowhere", video=False)


def test_count_mismatch_and_frame_id(tmp_path):
    d = _copy_sample(tmp_path)
    data = (d / "geometry.pbdata").read_bytes()
    frames = _split_geometry(data)
    (d / "geometry.pbdata").write_bytes(frame_geometry(frames[:-1]))
    with pytest.raises(ClipFormatError, match="12 frame annotations, geometry has 11"):
        read_clip(d, video=False)
    from nerflocbench.io._proto import annotation_data_pb2
    (d / "geometry.pbdata").write_bytes(data)
    seq = annotation_data_pb2.Sequence.FromString((SAMPLE / "annotation.pbdata").read_bytes())
    seq.frame_annotations[5].frame_id = 6
    (d / "annotation.pbdata").write_bytes(seq.SerializeToString())
    with pytest.raises(ClipFormatError, match="frame annotation 5 has frame_id 6"):
        read_clip(d, video=False)


@pytest.mark.parametrize("what", ["nan_transform", "short_intrinsics", "zero_focal",
                                  "bad_last_row", "no_camera", "length_past_end", "truncated"])
def test_bad_geometry_values(tmp_path, what):
    from nerflocbench.io._proto import a_r_capture_metadata_pb2 as ar
    d = _copy_sample(tmp_path)
    frames = [ar.ARFrame.FromString(f)
              for f in _split_geometry((d / "geometry.pbdata").read_bytes())]
    f = frames[4]
    if what == "nan_transform":
        f.camera.transform[5] = float("nan")
    elif what == "short_intrinsics":
        del f.camera.intrinsics[8]
    elif what == "zero_focal":
        f.camera.intrinsics[0] = 0.0
    elif what == "bad_last_row":
        f.camera.transform[12] = 2.0
    elif what == "no_camera":
        f.ClearField("camera")
    data = frame_geometry([x.SerializeToString() for x in frames])
    if what == "length_past_end":
        data = data + struct.pack("<I", 1000) + b"\x08\x01"
    elif what == "truncated":
        data = data[:-7]
    (d / "geometry.pbdata").write_bytes(data)
    with pytest.raises(ClipFormatError, match="clip clip"):
        read_clip(d, video=False)


def test_zero_scale_object_is_skipped_with_warning(tmp_path):
    from nerflocbench.io._proto import annotation_data_pb2
    d = _copy_sample(tmp_path)
    seq = annotation_data_pb2.Sequence.FromString((SAMPLE / "annotation.pbdata").read_bytes())
    seq.objects[0].scale[1] = 0.0
    (d / "annotation.pbdata").write_bytes(seq.SerializeToString())
    with pytest.warns(UserWarning, match="skipping object 0"):
        clip = read_clip(d, video=False)
    assert clip.objects == [] and all(a == {} for a in clip.annotations)


def test_category_rules(tmp_path):
    from nerflocbench.io._proto import annotation_data_pb2
    seq = annotation_data_pb2.Sequence.FromString((SAMPLE / "annotation.pbdata").read_bytes())
    seq.objects[0].category = "mug"  # not one of the nine
    # standalone folder under a class-named folder -> that class
    d = tmp_path / "shoe" / "take1"
    d.mkdir(parents=True)
    shutil.copy(SAMPLE / "geometry.pbdata", d)
    (d / "annotation.pbdata").write_bytes(seq.SerializeToString())
    assert read_clip(d, video=False).objects[0].category == "shoe"
    # no class anywhere -> unknown, with a warning
    d2 = tmp_path / "plain"
    shutil.copytree(d, d2)
    with pytest.warns(UserWarning, match="unknown"):
        assert read_clip(d2, video=False).objects[0].category == "unknown"
    # public layout: the id's class wins over Object.category
    root = tmp_path / "bucket"
    (root / "videos" / "chair" / "batch-24" / "33").mkdir(parents=True)
    (root / "annotations" / "chair" / "batch-24").mkdir(parents=True)
    shutil.copy(SAMPLE / "geometry.pbdata", root / "videos" / "chair" / "batch-24" / "33")
    shutil.copy(SAMPLE / "annotation.pbdata", root / "annotations" / "chair" / "batch-24" / "33.pbdata")
    clip = read_clip(root, clip_id="chair/batch-24/33", video=False)
    assert clip.clip_id == "chair/batch-24/33" and clip.objects[0].category == "chair"
    # the layout's clip folder given directly finds its annotation too
    assert read_clip(root / "videos" / "chair" / "batch-24" / "33",
                     video=False).objects[0].category == "chair"
    index = tmp_path / "index.txt"
    index.write_text("# clips\n\nchair/batch-24/33  # the one\n  chair/batch-24/33\n")
    clips = list(read_clips(root, index, video=False))
    assert [c.clip_id for c in clips] == ["chair/batch-24/33"] * 2
    assert isinstance(read_clips(root, index, video=False, lazy=False), list)
    index.write_text("chair/batch-24/34\n")
    with pytest.raises(ClipFormatError, match="batch-24/34"):
        list(read_clips(root, index, video=False))


# ----------------------------------------------------------------------------------- the writer
def make_clip(n=4, width=48, height=64, seed=0, with_frames=True) -> tuple[Clip, list]:
    """A small in-memory clip around one box; frames are smooth colour fields plus noise."""
    rng = np.random.default_rng(seed)
    k = np.array([[52.0, 0.0, 23.7], [0.0, 53.0, 32.4], [0.0, 0.0, 1.0]])
    rot = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    rot *= np.sign(np.linalg.det(rot))
    obj = ClipObject(object_id=3, category="book", rotation=rot,
                     translation=np.array([0.0, 0.0, 0.0]), scale=np.array([0.3, 0.2, 0.1]))
    poses = np.array([_look_at(np.array([0.8 * np.sin(a), 0.3, 0.8 * np.cos(a)]), [0, 0, 0])
                      for a in np.linspace(0, 0.8, n)])
    yy, xx = np.mgrid[0:height, 0:width]
    frames = []
    for i in range(n):
        base = np.stack([120 + 80 * np.sin(xx / 7 + i), 120 + 80 * np.cos(yy / 9 - i),
                         np.full_like(xx, 40 * i, dtype=float)], -1)
        frames.append(np.clip(base + rng.normal(0, 6, base.shape), 0, 255).astype(np.uint8))
    clip = Clip(clip_id="mem", width=width, height=height, intrinsics=np.repeat(k[None], n, 0),
                cam_to_world=poses, timestamps=100.0 + np.arange(n) / 30.0, objects=[obj],
                annotations=[{} for _ in range(n)],
                points_world=rng.normal(size=(5, 3)) * 0.1,
                plane_transforms=np.eye(4)[None],
                frame_reader=frames_from_arrays(frames) if with_frames else None)
    return clip, frames


def _psnr(a, b):
    mse = np.mean((a.astype(float) - b.astype(float)) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(255 ** 2 / mse)


def test_writer_round_trip_with_video(tmp_path):
    clip, frames = make_clip()
    out = write_objectron_clip(tmp_path / "book" / "w", clip, fps=30.0)
    assert {p.name for p in out.iterdir()} == {"video.MOV", "geometry.pbdata", "annotation.pbdata"}
    back = read_clip(out)
    assert back.has_video and (back.width, back.height) == (48, 64)
    assert np.allclose(back.intrinsics, clip.intrinsics, rtol=1e-6, atol=1e-5)
    assert np.allclose(back.cam_to_world, clip.cam_to_world, atol=1e-6)
    assert np.allclose(back.timestamps, clip.timestamps, atol=1e-12)
    ob, ob2 = clip.objects[0], back.objects[0]
    assert (ob2.object_id, ob2.category) == (3, "book")
    assert np.allclose(ob2.rotation, ob.rotation, atol=1e-6)
    assert np.allclose(ob2.translation, ob.translation, atol=1e-7)
    assert np.allclose(ob2.scale, ob.scale, atol=1e-7)
    kw = box_kp(ob.rotation, ob.translation, ob.scale)
    for i in range(clip.num_frames):
        kc = world_to_camera(kw, clip.cam_to_world[i])
        assert np.allclose(back.keypoints_3d(i, 3), kc, atol=1e-5)
        assert np.allclose(back.keypoints_2d(i, 3), project(kc, clip.intrinsics[i]), atol=1e-3)
        inside = [(0 <= u <= 48 and 0 <= v <= 64 and z > 0)
                  for (u, v), z in zip(project(kc, clip.intrinsics[i])[1:], kc[1:, 2])]
        assert back.visibility(i, 3) == pytest.approx(np.mean(inside))
    assert np.allclose(back.points_world, clip.points_world, atol=1e-6)
    assert np.allclose(back.plane_transforms, clip.plane_transforms)
    # frames: sequential and random access, lossless codec
    seq = list(back.iter_frames())
    assert len(seq) == 4 and all(f.shape == (64, 48, 3) and f.dtype == np.uint8 for f in seq)
    assert min(_psnr(a, b) for a, b in zip(seq, frames)) > 40
    for i in (3, 0, 2, 2, 1):
        assert _psnr(back.frame(i), frames[i]) > 40
    # and the writer reads its own output back through a second generation
    again = read_clip(write_objectron_clip(tmp_path / "again", back))
    assert np.allclose(again.cam_to_world, clip.cam_to_world, atol=1e-6)
    assert min(_psnr(a, b) for a, b in zip(again.iter_frames(), frames)) > 40


def test_writer_without_frames_and_stored_visibility(tmp_path):
    clip, _ = make_clip(with_frames=False)
    kc = np.zeros((9, 3))
    clip.annotations[1][3] = FrameAnnotation(np.zeros((9, 2)), kc, visibility=0.125)
    out = write_objectron_clip(tmp_path / "w", clip)
    assert not (out / "video.MOV").exists()
    back = read_clip(out, video=False)
    assert back.visibility(1, 3) == pytest.approx(0.125)
    with pytest.raises(ClipFormatError, match="missing video"):
        read_clip(out)


def test_writer_wire_format_matches_the_notes(tmp_path):
    """uint32 framing, unpacked plane transform, timestamp 0, NDC route, view = inverse."""
    from nerflocbench.io._proto import a_r_capture_metadata_pb2 as ar
    from nerflocbench.io._proto import annotation_data_pb2
    clip, _ = make_clip(with_frames=False)
    out = write_objectron_clip(tmp_path / "w", clip)
    raw = _split_geometry((out / "geometry.pbdata").read_bytes())
    assert len(raw) == clip.num_frames
    fr = ar.ARFrame.FromString(raw[0])
    plane = fr.plane_anchor[0].SerializeToString()
    # walk the plane anchor's fields: transform (field 2) must be 16 fixed32 entries (wire type 5)
    off, tags = 0, []
    while off < len(plane):
        key = plane[off]
        off += 1
        field, wt = key >> 3, key & 7
        tags.append((field, wt))
        if wt == 5:
            off += 4
        elif wt == 0:
            while plane[off] & 0x80:
                off += 1
            off += 1
        elif wt == 2:
            n = plane[off]
            off += 1 + n
    assert tags.count((2, 5)) == 16 and (2, 2) not in tags
    seq = annotation_data_pb2.Sequence.FromString((out / "annotation.pbdata").read_bytes())
    cam = fr.camera
    t = np.array(cam.transform).reshape(4, 4)
    v = np.array(cam.view_matrix).reshape(4, 4)
    p = np.array(cam.projection_matrix).reshape(4, 4)
    assert np.allclose(t @ v, np.eye(4), atol=1e-5)
    assert (cam.image_resolution_width, cam.image_resolution_height) == (64, 48)
    fa = seq.frame_annotations[0]
    assert fa.timestamp == 0.0 and fa.camera.view_matrix == cam.view_matrix
    kw = box_kp(clip.objects[0].rotation, clip.objects[0].translation, clip.objects[0].scale)
    for kp in fa.annotations[0].keypoints:
        x = v @ np.r_[kw[kp.id], 1.0]
        assert np.allclose([kp.point_3d.x, kp.point_3d.y, kp.point_3d.z], x[:3], atol=1e-5)
        assert kp.point_2d.depth == pytest.approx(-x[2], abs=1e-5)
        c = p @ x
        ndc = c[:3] / c[3]
        assert kp.point_2d.x == pytest.approx((1 + ndc[1]) / 2, abs=1e-5)
        assert kp.point_2d.y == pytest.approx((1 + ndc[0]) / 2, abs=1e-5)
    assert list(seq.objects[0].keypoints[1].__class__.DESCRIPTOR.fields_by_name) == \
        ["x", "y", "z", "confidence_radius", "name", "hidden"]
    assert np.allclose([[k.x, k.y, k.z] for k in seq.objects[0].keypoints], kw, atol=1e-6)


def test_landscape_and_resized_videos_are_turned_and_scaled(tmp_path):
    from nerflocbench.io.video import write_video
    import cv2
    clip, frames = make_clip(with_frames=False, width=48, height=64)
    out = write_objectron_clip(tmp_path / "w", clip)
    ref = read_clip(out, video=False)
    # landscape frames (the stored sensor orientation): the reader turns them clockwise
    land = [cv2.rotate(f, cv2.ROTATE_90_COUNTERCLOCKWISE) for f in frames]
    write_video(out / "video.MOV", land, (64, 48))
    c = read_clip(out)
    assert (c.width, c.height) == (48, 64)
    assert np.array_equal(c.frame(2), frames[2])
    assert np.allclose(c.intrinsics, ref.intrinsics)
    # half-size portrait frames: K and pixel keypoints scale by 0.5, 3D keypoints do not
    half = [cv2.resize(f, (24, 32), interpolation=cv2.INTER_AREA) for f in frames]
    write_video(out / "video.MOV", half, (24, 32))
    c = read_clip(out)
    assert (c.width, c.height) == (24, 32)
    assert np.allclose(c.intrinsics[:, :2], ref.intrinsics[:, :2] * 0.5)
    assert np.allclose(c.keypoints_2d(1, 3), ref.keypoints_2d(1, 3) * 0.5)
    assert np.allclose(c.keypoints_3d(1, 3), ref.keypoints_3d(1, 3))
    assert np.array_equal(c.frame(1), half[1])
    # a video with the wrong number of frames
    write_video(out / "video.MOV", frames[:3], (48, 64))
    with pytest.raises(ClipFormatError, match="3 frames, geometry has 4"):
        read_clip(out)
    # an unreadable video
    (out / "video.MOV").write_bytes(b"not a video at all" * 10)
    with pytest.raises(ClipFormatError, match="video"):
        read_clip(out)


def test_frame_cache_is_bounded(tmp_path):
    clip, frames = make_clip(n=6)
    back = read_clip(write_objectron_clip(tmp_path / "w", clip))
    reader = back.frame_reader
    for i in (5, 0, 1, 2, 3, 4, 0):
        assert np.array_equal(back.frame(i), frames[i])
        assert len(reader._cache) <= reader.cache_size
    with pytest.raises(IndexError):
        back.frame(6)
    import pickle
    copy = pickle.loads(pickle.dumps(reader))  # e.g. into a DataLoader worker
    assert np.array_equal(copy(4), frames[4])
    # iteration verifies the count it was promised against the stream
    from nerflocbench.io.video import VideoFrames
    short = VideoFrames(reader.path, 5, False, (48, 64), "mem")
    with pytest.raises(ClipFormatError, match="more than the 5 frames"):
        list(short.iter_frames())
    long = VideoFrames(reader.path, 7, False, (48, 64), "mem")
    with pytest.raises(ClipFormatError, match="ended after 6 frames"):
        list(long.iter_frames())


# ------------------------------------------------------------------------- generated modules
def _serialized_descriptor(py_file: Path) -> bytes:
    """The bytes passed to AddSerializedFile in a generated *_pb2.py."""
    tree = ast.parse(py_file.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "AddSerializedFile":
            return ast.literal_eval(node.args[0])
    raise AssertionError(f"no AddSerializedFile in {py_file}")


def test_committed_pb2_modules_match_the_proto_files(tmp_path):
    import grpc_tools  # noqa: F401 - part of the test install (grpcio-tools): never skipped
    import importlib.util
    spec = importlib.util.spec_from_file_location(
        "regenerate", REPO / "data_specs" / "objectron" / "regenerate.py")
    regen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(regen)
    fresh = regen.regenerate(tmp_path)
    committed = REPO / "nerflocbench" / "io" / "_proto"
    assert len(fresh) == 3
    for f in fresh:
        assert _serialized_descriptor(committed / f.name) == _serialized_descriptor(f), f.name
        # generated imports are package-relative, so the modules work inside nerflocbench
        assert not re.search(r"^import \w+_pb2", (committed / f.name).read_text(), re.M)
    assert "from . import object_pb2" in (committed / "annotation_data_pb2.py").read_text()


def _gencode_version(py_file: Path) -> tuple[int, int, int]:
    """The protobuf version a generated module demands of the runtime (its gencode version)."""
    tree = ast.parse(py_file.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and \
                getattr(node.func, "attr", "") == "ValidateProtobufRuntimeVersion":
            return tuple(ast.literal_eval(a) for a in node.args[1:4])
    raise AssertionError(f"no runtime version check in {py_file}")


def test_protobuf_pin_covers_the_generated_code():
    """pyproject's protobuf requirement must not allow a runtime older than the gencode."""
    import google.protobuf
    committed = REPO / "nerflocbench" / "io" / "_proto"
    need = max(_gencode_version(p) for p in committed.glob("*_pb2.py"))
    installed = tuple(int(x) for x in google.protobuf.__version__.split(".")[:3])
    assert installed >= need  # the modules import (they did above) with this runtime
    text = (REPO / "pyproject.toml").read_text()
    m = re.search(r'"protobuf\s*>=\s*([0-9.]+)', text)
    assert m, "pyproject.toml has no protobuf>= requirement"
    pin = tuple(int(x) for x in (m.group(1).split(".") + ["0", "0"])[:3])
    assert pin >= need, f"pin protobuf>={'.'.join(map(str, need))} (pyproject says {m.group(1)})"


def test_pb2_modules_describe_the_notes_field_numbers():
    from nerflocbench.io._proto import a_r_capture_metadata_pb2 as ar
    from nerflocbench.io._proto import annotation_data_pb2 as an
    from nerflocbench.io._proto import object_pb2 as ob

    def nums(msg):
        return {f.name: f.number for f in msg.DESCRIPTOR.fields}

    assert an.DESCRIPTOR.package == "xeno.pursuit.proto"
    assert ar.DESCRIPTOR.package == "research.compvideo.arcapture"
    assert nums(ob.Object) == dict(id=1, category=2, type=3, rotation=4, translation=5, scale=6,
                                   keypoints=7, method=8)
    assert nums(an.FrameAnnotation) == dict(frame_id=1, annotations=2, camera=3, timestamp=4,
                                            plane_center=5, plane_normal=6)
    assert nums(ar.ARFrame) == dict(timestamp=1, depth_data=2, depth_data_timestamp=3, camera=4,
                                    light_estimate=5, face_anchor=6, plane_anchor=7,
                                    raw_feature_points=8, motion_manager_snapshot=9)
    assert nums(ar.ARCamera) == dict(tracking_state=1, tracking_state_reason=2, transform=3,
                                     euler_angles=4, image_resolution_width=5,
                                     image_resolution_height=6, intrinsics=7,
                                     projection_matrix=8, view_matrix=9)
    assert nums(ar.ARPlaneAnchor) == dict(identifier=1, transform=2, alignment=3, geometry=4,
                                          center=5, extent=6)
    assert nums(ar.ARPointCloud) == dict(count=1, point=2, identifier=3)
    assert ar.ARPlaneAnchor.DESCRIPTOR.fields_by_name["transform"].is_packed is False
    assert ar.ARCamera.DESCRIPTOR.fields_by_name["transform"].is_packed is True
