"""Shard schema round trip, version refusal, validation, splits."""

import pickle

import h5py
import numpy as np
import pytest
import torch

from nerflocbench.dataset import reader, schema, shard_checks, writer
from nerflocbench.errors import NerfLocBenchError
from nerflocbench.dataset.splits import (clip_hash_fraction, parse_fractions, split_of_clip,
                                         view_in_split)


def fake_arrays(v=3, o=2, h=6, w=4, n=5, seed=0):
    rng = np.random.default_rng(seed)
    arrays = {
        "views/frame_index": np.arange(v) * 3,
        "views/cam_to_world": np.tile(np.eye(4), (v, 1, 1)),
        "views/is_novel": np.zeros(v, np.uint8),
        "views/up": np.tile([0.0, -1.0, 0.0], (v, 1)),
        "views/gt_corners": rng.normal(size=(v, o, 9, 3)).astype(np.float32),
        "views/gt_visibility": rng.uniform(size=(v, o)).astype(np.float32),
        "objects/category": ["cup", "chair"][:o],
        "objects/category_id": np.array([6, 5][:o]),
        "objects/instance_id": np.arange(o),
        "objects/scale": np.ones((o, 3)),
    }
    for s in ("fine", "coarse"):
        samples = rng.uniform(size=(v, h, w, n, 4)).astype(np.float32)
        samples[..., 3] *= 1e6  # beyond float16: must be clamped, not inf
        arrays[f"views/{s}/samples"] = samples
        kmat = np.array([[0.9 * w, 0, w / 2], [0, 0.9 * w, h / 2], [0, 0, 1.0]])
        if s == "coarse":                       # f / coarse_focal_divisor, as a build has it
            kmat[[0, 1], [0, 1]] /= ATTRS["coarse_focal_divisor"]
        arrays[f"views/{s}/K"] = np.tile(kmat, (v, 1, 1))
        arrays[f"views/{s}/rgb"] = rng.integers(0, 255, size=(v, h, w, 3), dtype=np.uint8)
        arrays[f"views/{s}/depth"] = rng.uniform(size=(v, h, w))
        arrays[f"views/{s}/opacity"] = rng.uniform(size=(v, h, w))
        arrays[f"views/{s}/t"] = np.tile(np.linspace(0.5, 4.0, n), (v, 1))
    return arrays


ATTRS = {"clip_id": "cup/batch-1/2", "nerf_psnr_heldout": 27.5, "config_hash": "abc",
         "near": 0.5, "far": 4.2, "classes": list(schema.OBJECTRON_CLASSES),
         "coarse_focal_divisor": 1.5, "sample_spacing": 0.7, "fit_iterations": 260}


def test_round_trip(tmp_path):
    arrays = fake_arrays()
    path = writer.write_shard(tmp_path / "a.h5", arrays, ATTRS)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.h5"]   # no temporary left
    with reader.open_shard(path) as shard:
        assert shard.num_views == 3 and shard.num_objects == 2
        assert shard.categories() == ["cup", "chair"]
        assert shard.attrs["clip_id"] == "cup/batch-1/2"
        assert shard.attrs["schema_version"] == schema.load_schema().version
        assert shard.classes[:9] == list(schema.OBJECTRON_CLASSES)
        s = shard["views/fine/samples"]
        assert s.dtype == np.float16 and s.shape == (3, 6, 4, 5, 4)
        got = s[1].astype(np.float32)
        want = arrays["views/fine/samples"][1]
        assert np.allclose(got[..., :3], want[..., :3], atol=1e-3)
        assert np.all(np.isfinite(got)) and got[..., 3].max() <= schema.SIGMA_MAX
        view = shard.read_view(2)
        np.testing.assert_array_equal(view["views/coarse/rgb"], arrays["views/coarse/rgb"][2])
        np.testing.assert_allclose(view["views/gt_corners"], arrays["views/gt_corners"][2])
    assert shard_checks.validate_shard(path) == []


def test_writer_rejects_wrong_shapes(tmp_path):
    arrays = fake_arrays()
    arrays["views/coarse/depth"] = arrays["views/coarse/depth"][:, :, :3]
    with pytest.raises(schema.ShardError, match="dimension W"):
        writer.write_shard(tmp_path / "b.h5", arrays, ATTRS)
    del arrays["views/coarse/depth"]
    with pytest.raises(schema.ShardError, match="missing dataset views/coarse/depth"):
        writer.write_shard(tmp_path / "b.h5", arrays, ATTRS)
    assert not (tmp_path / "b.h5").exists()


def test_writer_rejects_bad_classes(tmp_path):
    with pytest.raises(schema.ShardError, match="nine Objectron classes"):
        writer.write_shard(tmp_path / "c.h5", fake_arrays(), {**ATTRS, "classes": ["cup", "chair"]})


def test_reader_refuses_newer_schema(tmp_path):
    path = writer.write_shard(tmp_path / "a.h5", fake_arrays(), ATTRS)
    with h5py.File(path, "r+") as f:
        f.attrs["schema_version"] = schema.load_schema().version + 1
    with pytest.raises(schema.ShardError, match="newer than this toolkit"):
        reader.open_shard(path)
    assert "newer" in shard_checks.validate_shard(path)[0]


def test_validate_finds_problems(tmp_path):
    path = writer.write_shard(tmp_path / "a.h5", fake_arrays(), ATTRS)
    with h5py.File(path, "r+") as f:
        del f["views/gt_visibility"]
        f.attrs["near"] = "far away"
    problems = " | ".join(shard_checks.validate_shard(path))
    assert "missing dataset views/gt_visibility" in problems
    assert "attribute near" in problems
    (tmp_path / "junk.h5").write_bytes(b"not hdf5 at all")
    assert "not a readable HDF5 file" in shard_checks.validate_shard(tmp_path / "junk.h5")[0]


def test_validate_value_checks(tmp_path):
    arrays = fake_arrays()
    arrays["objects/category_id"] = np.array([6, 6])  # says cup, cup; categories say cup, chair
    arrays["views/fine/t"] = arrays["views/fine/t"][:, ::-1].copy()
    path = writer.write_shard(tmp_path / "a.h5", arrays, ATTRS)
    problems = " | ".join(shard_checks.validate_shard(path))
    assert "disagrees with category_id" in problems
    assert "views/fine/t is not increasing" in problems


def test_no_pickled_objects(tmp_path):
    path = writer.write_shard(tmp_path / "a.h5", fake_arrays(), ATTRS)
    with h5py.File(path, "r") as f:
        dsets = []
        f.visititems(lambda n, o: dsets.append(o) if isinstance(o, h5py.Dataset) else None)
        assert len(dsets) == len(schema.load_schema().datasets)
        for d in dsets:  # numbers or UTF-8 strings only: nothing opaque, nothing pickled
            assert d.dtype.kind in "iuf" or h5py.check_string_dtype(d.dtype) is not None, d.name
        assert h5py.check_string_dtype(f["objects/category"].dtype).encoding == "utf-8"


def test_split_hash_is_stable_and_matches_fractions():
    ids = [f"chair/batch-{i // 50}/{i % 50}" for i in range(3000)]
    splits = [split_of_clip(c) for c in ids]
    frac = {s: splits.count(s) / len(ids) for s in ("train", "val", "test-scenes")}
    assert abs(frac["train"] - 0.7) < 0.03 and abs(frac["val"] - 0.1) < 0.02
    # documented rule, recomputed independently
    import hashlib
    u = int.from_bytes(hashlib.sha256(b"chair/batch-24/33").digest()[:8], "big") / 2 ** 64
    assert clip_hash_fraction("chair/batch-24/33") == u
    assert split_of_clip("x", fractions=(1, 0, 0)) == "train"
    assert split_of_clip("x", fractions=(0, 0, 1)) == "test-scenes"
    assert split_of_clip("a", public_test_ids=["a"], public_train_ids=["b"]) == "test-scenes"
    with pytest.raises(ValueError):
        split_of_clip("c", public_test_ids=["a"], public_train_ids=["b"])
    assert parse_fractions("70/10/20") == pytest.approx((0.7, 0.1, 0.2))


def test_test_views_are_not_in_train():
    for v in range(20):
        assert view_in_split("train", "train", v) != view_in_split("test-views", "train", v)
    assert [v for v in range(10) if view_in_split("test-views", "train", v)] == [4, 9]
    assert not view_in_split("train", "val", 0)
    assert view_in_split("val", "val", 4)


def test_horizontal_flip_is_the_mirrored_view(tmp_path):
    """Mirroring a view: the box's corners project onto the mirrored pixels, the mirrored box
    is a true right-handed box in Objectron order with the same sizes, and twice is identity."""
    import torch
    from nerflocbench.dataset.torch_dataset import flip_horizontal
    from nerflocbench.geometry.boxes import box_from_corners, corners_from_box
    h, w = 6, 8
    k = torch.tensor([[7.0, 0, 3.1], [0, 7.0, 2.9], [0, 0, 1]], dtype=torch.float64)
    rot = np.array([[0.8, 0, 0.6], [0, 1, 0], [-0.6, 0, 0.8]])
    kp = torch.as_tensor(np.asarray(corners_from_box(rot, [0.2, 0.1, 2.0], [0.3, 0.2, 0.1])),
                         dtype=torch.float32)[None]
    rays = torch.arange(h * w * 3, dtype=torch.float32).reshape(h, w, 3)
    item = {"fine_K": k, "fine_rgb": rays, "up": torch.tensor([0.1, -0.9, 0.2]),
            "gt_corners": kp, "gt_visibility": torch.ones(1), "gt_ignore": torch.zeros(1, dtype=torch.bool)}
    out = flip_horizontal(item)
    torch.testing.assert_close(out["fine_rgb"][:, 0], rays[:, -1])
    def proj(kk, p):
        return (p[..., :2] / p[..., 2:]) * torch.stack([kk[0, 0], kk[1, 1]]).float() + \
            torch.stack([kk[0, 2], kk[1, 2]]).float()
    u0 = proj(k, kp[0])
    u1 = proj(out["fine_K"], out["gt_corners"][0])
    # the mirror of keypoint i sits at pixel W - u (centre) / its relabelled corner
    torch.testing.assert_close(u1[0], torch.stack([w - u0[0, 0], u0[0, 1]]))
    order = [0] + [1 + (c ^ 4) for c in range(8)]
    torch.testing.assert_close(u1, torch.stack([w - u0[order, 0], u0[order, 1]], -1))
    r, c, s = box_from_corners(out["gt_corners"][0, 1:].double().numpy())
    assert np.linalg.det(r) > 0.999
    np.testing.assert_allclose(s, [0.3, 0.2, 0.1], atol=1e-5)
    np.testing.assert_allclose(np.asarray(corners_from_box(r, c, s)), out["gt_corners"][0].numpy(),
                               atol=1e-5)
    torch.testing.assert_close(out["up"], torch.tensor([-0.1, -0.9, 0.2]))
    back = flip_horizontal(out)
    for key in ("fine_K", "fine_rgb", "up", "gt_corners"):
        torch.testing.assert_close(back[key], item[key])


def test_augmentations_are_deterministic_per_seed_and_epoch(tmp_path):
    import torch
    from nerflocbench.dataset.torch_dataset import NeRFLocDataset
    from fixtures.fake_bench import make_fake_bench
    bench = make_fake_bench(tmp_path / "b", clips=1, views=4, splits=["train"])
    def draw(epoch, seed=0):
        ds = NeRFLocDataset(bench, "train", modality="X+C", augment=True, seed=seed)
        ds.set_epoch(epoch)
        return [ds[i] for i in range(len(ds))]
    a, b, c = draw(0), draw(0), draw(1)
    for x, y in zip(a, b):
        for key in x:
            if torch.is_tensor(x[key]):
                torch.testing.assert_close(x[key], y[key])
    assert any(not torch.equal(x["fine_rgb"], y["fine_rgb"]) for x, y in zip(a, c))
    plain = NeRFLocDataset(bench, "train", modality="X+C")
    flipped = [not torch.allclose(x["gt_corners"], p["gt_corners"]) for x, p in
               zip(draw(0) + draw(1) + draw(2), [plain[i] for i in range(len(plain))] * 3)]
    assert 0 < sum(flipped) < len(flipped)


def test_cached_items_are_the_items_read_and_augmented_alike(tmp_path):
    """``cache_mb`` keeps items as read: every epoch's augmented items are those of an
    uncached dataset, bit for bit, the cache holds no augmented copy, and it stops at its
    size (one item's worth keeps one item)."""
    import torch
    from nerflocbench.dataset.torch_dataset import NeRFLocDataset
    from fixtures.fake_bench import make_fake_bench
    bench = make_fake_bench(tmp_path / "b", clips=1, views=4, splits=["train"])
    kw = dict(modality="X+C+D", augment=True, seed=3, scale_jitter=0.2)
    plain, cached = NeRFLocDataset(bench, "train", **kw), NeRFLocDataset(bench, "train",
                                                                          cache_mb=64, **kw)
    for epoch in (0, 1, 2):
        plain.set_epoch(epoch)
        cached.set_epoch(epoch)
        for i in range(len(plain)):
            x, y = plain[i], cached[i]
            assert x.keys() == y.keys()
            for key in x:
                if torch.is_tensor(x[key]):
                    assert torch.equal(x[key], y[key]), (epoch, i, key)
                else:
                    assert x[key] == y[key]
    assert len(cached._cache) == len(plain)
    raw = NeRFLocDataset(bench, "train", modality="X+C+D")
    for i, item in cached._cache.items():
        assert all(torch.equal(v, raw[i][k]) for k, v in item.items() if torch.is_tensor(v))
    size = sum(v.numel() * v.element_size() for v in raw[0].values() if torch.is_tensor(v))
    one = NeRFLocDataset(bench, "train", modality="X+C+D", cache_mb=1.5 * size / 2 ** 20)
    [one[i] for i in range(len(one))]
    assert len(one._cache) == 1
    assert len(pickle.loads(pickle.dumps(cached))._cache) == 0      # never sent to workers
    with pytest.raises(NerfLocBenchError, match="cache_mb"):
        NeRFLocDataset(bench, "train", cache_mb=-1)


def test_scale_world_is_the_same_picture_of_a_scaled_world(tmp_path):
    """Scaling the world about the camera: every sample's opacity, colour and pixel stays,
    depths, t and corners scale (the box keeps its orientation and grows by s); the dataset
    draws the factor per (seed, epoch, item) inside [1 / (1 + j), 1 + j]."""
    import torch
    from nerflocbench.dataset.torch_dataset import NeRFLocDataset, scale_world
    from nerflocbench.geometry.boxes import box_from_corners
    from fixtures.fake_bench import make_fake_bench
    bench = make_fake_bench(tmp_path / "b", clips=1, views=4, splits=["train"])
    plain = NeRFLocDataset(bench, "train", modality="X+C+D")
    item = plain[0]
    s = 1.25
    out = scale_world(item, s)
    def alpha(it):
        dt = it["t"][1] - it["t"][0]
        return 1 - torch.exp(-it["fine_samples"].float()[..., 3] * dt)
    torch.testing.assert_close(alpha(out), alpha(item), atol=2e-3, rtol=0)
    torch.testing.assert_close(out["fine_samples"][..., :3], item["fine_samples"][..., :3])
    torch.testing.assert_close(out["fine_rgb"], item["fine_rgb"])
    torch.testing.assert_close(out["fine_depth"], item["fine_depth"] * s)
    torch.testing.assert_close(out["t"], item["t"] * s)
    for key in ("fine_K", "up", "gt_visibility", "gt_ignore", "fine_opacity"):
        torch.testing.assert_close(out[key], item[key])
    proj = lambda p: p[..., :2] / p[..., 2:]                      # noqa: E731
    torch.testing.assert_close(proj(out["gt_corners"]), proj(item["gt_corners"]))
    r0, c0, s0 = box_from_corners(item["gt_corners"][0, 1:].double().numpy())
    r1, c1, s1 = box_from_corners(out["gt_corners"][0, 1:].double().numpy())
    np.testing.assert_allclose(r1, r0, atol=1e-5)
    np.testing.assert_allclose(s1, s0 * s, rtol=1e-5)
    with pytest.raises(NerfLocBenchError):
        scale_world(item, 0.0)
    with pytest.raises(NerfLocBenchError):
        NeRFLocDataset(bench, "train", scale_jitter=-0.1)

    def ratios(epoch, seed=0):
        ds = NeRFLocDataset(bench, "train", modality="X", augment=True, scale_jitter=0.2,
                            seed=seed)
        ds.set_epoch(epoch)
        return np.array([float(ds[i]["t"][0] / plain[i]["t"][0]) for i in range(len(ds))])
    a, b, c = ratios(0), ratios(0), ratios(1)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.all((a >= 1 / 1.2 - 1e-6) & (a <= 1.2 + 1e-6)) and np.ptp(np.r_[a, c]) > 0.01


@pytest.mark.parametrize("dtype", [torch.float16, torch.float32])
def test_colour_jitter_changes_colours_only_and_never_its_input(dtype):
    """The jitter returns new samples of the input's dtype: rgb changed, sigma as it was; the
    input (a cached item) is untouched, float32 samples too (no in-place view of them)."""
    from nerflocbench.dataset.torch_dataset import jitter_colour
    g = torch.Generator().manual_seed(0)
    item = {"fine_samples": torch.rand(5, 4, 3, 4, generator=g).to(dtype),
            "fine_rgb": torch.rand(5, 4, 3, generator=g)}
    keep = {k: v.clone() for k, v in item.items()}
    out = jitter_colour(item, np.random.default_rng(0))
    assert all(torch.equal(item[k], keep[k]) for k in item)
    s = out["fine_samples"]
    assert s.dtype == dtype and s.is_contiguous() and s.shape == item["fine_samples"].shape
    assert torch.equal(s[..., 3], item["fine_samples"][..., 3])
    assert not torch.equal(s[..., :3], item["fine_samples"][..., :3])
    assert float(s[..., :3].min()) >= 0 and float(s[..., :3].max()) <= 1
