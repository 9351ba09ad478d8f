"""Dense predictions: anchor assignment, duplicate suppression, upright boxes, NeRF-Loc's
dense decoder and metric class sizes."""

import math

import pytest
import torch

from nerflocbench.geometry.boxes import UNIT_BOX_KEYPOINTS
from nerflocbench.model import NeRFLoc
from nerflocbench.model.heads import BoxHead, upright_rotation
from nerflocbench.training.detections import decode, suppress_duplicates
from nerflocbench.detection.losses import SetCriterion
from nerflocbench.detection.matcher import anchor_match

from test_model import fake_batch, small_cfg

torch.set_num_threads(1)
UNIT = torch.tensor(UNIT_BOX_KEYPOINTS[1:], dtype=torch.float32)


def box(centre, size=(0.2, 0.2, 0.2)):
    return torch.tensor(centre)[None] + UNIT * torch.tensor(size)


def test_anchor_match_takes_the_k_nearest_and_resolves_conflicts():
    anchors = torch.tensor([[[0.0, 0, 0], [0.1, 0, 0], [0.2, 0, 0], [1.0, 0, 0], [1.05, 0, 0],
                             [5.0, 0, 0]]])
    tgt = [{"corners": torch.stack([box([0.04, 0, 0]), box([1.02, 0, 0])])}]
    (pi, gi), = anchor_match(anchors, tgt, k=2)
    assert pi.tolist() == [0, 1, 3, 4] and gi.tolist() == [0, 0, 1, 1]
    # k = 3: anchor 2 (0.2) is among box 0's three nearest; box 1's third is anchor 2 too
    # (0.82 away) but box 0 is nearer, so it stays box 0's; anchor 5 is nobody's
    (pi, gi), = anchor_match(anchors, tgt, k=3)
    assert pi.tolist() == [0, 1, 2, 3, 4] and gi.tolist() == [0, 0, 0, 1, 1]
    (pi, gi), = anchor_match(anchors, [{"corners": torch.zeros(0, 8, 3)}], k=3)
    assert len(pi) == 0 and len(gi) == 0


def test_dense_criterion_uses_the_anchors_not_the_predictions():
    anchors = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]]])
    gt = box([1.1, 0, 0])
    corners = torch.stack([box([0.0, 0, 0]), box([1.0, 0, 0]), box([1.1, 0, 0])])[None]
    logits = torch.zeros(1, 3, 10)
    tgt = [{"labels": torch.tensor([2]), "corners": gt[None]}]
    crit = SetCriterion(anchor_k=1)
    dense = crit({"logits": logits, "corners": corners, "anchors": anchors}, tgt)
    hung = crit({"logits": logits, "corners": corners}, tgt)
    # Hungarian picks the perfect prediction (index 2), the anchors the nearest anchor (1)
    assert hung["loss_l1"].item() == pytest.approx(0.0, abs=1e-6)
    assert dense["loss_l1"].item() == pytest.approx(0.1 / 3, abs=1e-5)
    assert dense["num_boxes"] == 1


def test_suppress_duplicates_keeps_one_per_object_and_class():
    c = torch.stack([box([0, 0, 0]), box([0.05, 0, 0]), box([0.02, 0, 0]), box([1.0, 0, 0])])
    labels = torch.tensor([1, 1, 2, 1])
    order = torch.tensor([0, 1, 2, 3])
    # 0.05 < 0.5 * 0.2: box 1 duplicates box 0; box 2 is another class; box 3 is far
    assert suppress_duplicates(c, labels, order, 10) == [0, 2, 3]
    assert suppress_duplicates(c, labels, order, 2) == [0, 2]
    assert suppress_duplicates(c, labels, torch.tensor([1, 0, 3]), 10) == [1, 3]


def test_decode_suppresses_only_dense_outputs():
    t = torch.linspace(1.0, 2.0, 4)[None]
    corners = torch.stack([box([0, 0, 0]), box([0.01, 0, 0])])[None]
    logits = torch.tensor([[[0.0, 5.0, -9], [0.0, 4.0, -9]]])
    out = {"logits": logits, "corners": corners}
    assert len(decode(out, t)[0]) == 2
    assert len(decode({**out, "anchors": corners.mean(-2)}, t)[0]) == 1


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5, math.pi])
def test_upright_rotation_is_a_yaw_about_up(yaw):
    g = torch.Generator().manual_seed(3)
    up = torch.nn.functional.normalize(torch.randn(5, 3, generator=g), dim=-1)
    cs = torch.tensor([math.cos(yaw), math.sin(yaw)]).expand(5, 2) * 3.0   # any scale
    r = upright_rotation(cs, up)
    eye = torch.eye(3).expand(5, 3, 3)
    assert torch.allclose(r.transpose(-1, -2) @ r, eye, atol=1e-5)
    assert torch.allclose(torch.linalg.det(r), torch.ones(5), atol=1e-5)
    assert torch.allclose(r[..., 1], up, atol=1e-6)
    # the yaw is the angle from yaw 0, measured about up
    r0 = upright_rotation(torch.tensor([1.0, 0.0]).expand(5, 2), up)
    cosang = (r0[..., 0] * r[..., 0]).sum(-1)
    assert torch.allclose(cosang, torch.full((5,), math.cos(yaw)), atol=1e-5)
    # the camera's x axis as up (degenerate for the default reference) still works
    rx = upright_rotation(torch.tensor([[1.0, 0.0]]), torch.tensor([[1.0, 0, 0]]))
    assert torch.allclose(rx[0].T @ rx[0], torch.eye(3), atol=1e-6)


def test_upright_box_head_gives_boxes_standing_on_up():
    head = BoxHead(16, upright=True)
    h = torch.randn(2, 4, 16)
    up = torch.nn.functional.normalize(torch.randn(2, 3), dim=-1)
    centre, size, rot = head.parts(h, None, up)
    assert torch.allclose(rot[..., 1], up[:, None].expand(-1, 4, -1), atol=1e-6)
    with pytest.raises(ValueError):
        head(h)


def _spatial(**kw):
    return small_cfg(tokens="spatial", depth_group=2, head="box", class_sizes=True, **kw)


def test_dense_decoder_predicts_one_box_per_token_around_its_anchor():
    torch.manual_seed(0)
    model = NeRFLoc(_spatial(decoder="dense"))
    batch = fake_batch(2)
    batch["up"] = torch.tensor([[0.0, -1.0, 0.0], [0.0, -0.8, 0.6]])
    out = model(batch)
    tokens = -(-10 // 3) * -(-7 // 3) * -(-6 // 2)
    assert out["logits"].shape == (2, tokens, 10)
    assert out["corners"].shape == (2, tokens, 8, 3)
    assert out["anchors"].shape == (2, tokens, 3)
    # the anchors are the fine stream's cell centres; every parameter is used
    assert torch.equal(out["anchors"], model.tokenizers["fine"].positions)
    (out["logits"].sum() + out["corners"].sum()).backward()
    assert not [n for n, p in model.named_parameters() if p.grad is None]
    assert not hasattr(model, "queries") and not hasattr(model, "decoder")
    with pytest.raises(ValueError):
        NeRFLoc(small_cfg(tokens="slice", decoder="dense"))
    with pytest.raises(ValueError):
        NeRFLoc(_spatial(decoder="per-pixel"))


def test_metric_class_sizes_follow_the_views_range():
    """With metric sizes, the same content seen with a sample range twice as long gives a box
    half as big in normalised units (the same size in metres)."""
    torch.manual_seed(0)
    model = NeRFLoc(_spatial(decoder="dense", metric_sizes=True, upright=True)).eval()
    batch = fake_batch(1)
    batch["up"] = torch.tensor([[0.0, -1.0, 0.0]])
    for s in ("fine", "coarse"):     # no density: alpha (which depends on the spacing) is 0
        batch[f"{s}_samples"][..., 3] = 0.0
    longer = dict(batch, t=0.5 + (batch["t"] - 0.5) * 2.0)
    model.tokenizers["fine"].pos.weight.data.zero_()     # same content, same features
    model.tokenizers["coarse"].pos.weight.data.zero_()
    with torch.no_grad():
        a, b = model(batch), model(longer)

    def edge(c):
        return (c[..., 4, :] - c[..., 0, :]).norm(dim=-1)
    assert torch.allclose(edge(a["corners"]), 2.0 * edge(b["corners"]), rtol=1e-4)
    # upright: every box's y edge is parallel to up
    y = a["corners"][0, :, 2, :] - a["corners"][0, :, 0, :]
    assert torch.allclose(torch.nn.functional.normalize(y, dim=-1),
                          batch["up"].expand_as(y), atol=1e-5)


def test_size_term_is_blind_to_the_centre_and_pulls_inflated_boxes_back():
    gt = box([0.0, 0, 0], (0.1, 0.2, 0.3))
    tgt = [{"labels": torch.tensor([1]), "corners": gt[None]}]
    logits = torch.zeros(1, 1, 10)
    crit = SetCriterion(weight_size=1.0)
    shifted = box([0.05, 0.0, 0.0], (0.1, 0.2, 0.3))[None, None]
    assert crit({"logits": logits, "corners": shifted}, tgt)["loss_size"].item() < 1e-5
    big = box([0.05, 0.0, 0.0], (0.2, 0.4, 0.6))[None, None]
    out = crit({"logits": logits, "corners": big}, tgt)
    assert out["loss_size"].item() == pytest.approx(math.log(2.0), rel=1e-4)
    # with the centre off by half the smallest edge, the corner L1 alone does not mind the
    # inflated box (flat), the size term does
    l1_only = SetCriterion(weight_iou=0.0)
    a = l1_only({"logits": logits, "corners": shifted}, tgt)["loss"].item()
    b = l1_only({"logits": logits, "corners": box([0.05, 0, 0], (0.2, 0.2, 0.3))[None, None]},
                tgt)["loss"].item()
    assert a == pytest.approx(b, abs=1e-6)
    assert SetCriterion(weight_iou=0.0, weight_size=1.0)(
        {"logits": logits, "corners": box([0.05, 0, 0], (0.2, 0.2, 0.3))[None, None]},
        tgt)["loss"].item() > a + 0.1
    # weight 0 (the default): the loss is the DETR one
    assert SetCriterion()({"logits": logits, "corners": big}, tgt)["loss"].item() == \
        pytest.approx(SetCriterion(weight_size=0.0)({"logits": logits, "corners": big},
                                                    tgt)["loss"].item())


def test_dense_decoder_with_patch_tokens_without_samples():
    """Without X the tokens are patches; their anchors are the patch centre rays at the middle
    of the range, so the modality ablation keeps the dense decoder."""
    torch.manual_seed(0)
    model = NeRFLoc(_spatial(decoder="dense", modality="C+D"))
    assert model.token_kind == "patch"
    batch = {k: v for k, v in fake_batch(2).items() if not k.endswith("_samples")}
    batch["up"] = torch.tensor([[0.0, -1.0, 0.0], [0.0, -0.8, 0.6]])
    out = model(batch)
    assert out["anchors"].shape == (2, 4 * 3, 3) and out["corners"].shape == (2, 12, 8, 3)
    assert torch.allclose(out["anchors"][..., 2], torch.zeros(2, 12), atol=1e-6)  # mid range


def test_class_size_prior_ignores_the_no_object_class():
    """The size a prediction's class suggests comes from its object classes only: how sure the
    network is that there is an object at all does not change the box (it pulled the boxes of
    unsure predictions towards the size of no object, which nothing trains)."""
    torch.manual_seed(0)
    model = NeRFLoc(_spatial(decoder="dense", metric_sizes=True, upright=True)).eval()
    assert model.class_log_size.shape == (9, 3)      # one per object class, none for "no object"
    with torch.no_grad():
        model.class_log_size.normal_()
    batch = fake_batch(1)
    batch["up"] = torch.tensor([[0.0, -1.0, 0.0]])
    with torch.no_grad():
        a = model(batch)
        model.class_head.bias[-1] += 5.0               # far more sure that nothing is there
        b = model(batch)
        model.class_head.bias[0] += 5.0                # more sure it is class 0: other size
        c = model(batch)
    assert not torch.allclose(a["logits"], b["logits"])
    assert torch.allclose(a["corners"], b["corners"], atol=1e-6)
    assert not torch.allclose(a["corners"], c["corners"], atol=1e-4)


def _volume_batch(h=12, w=10, n=16):
    """One view: K, t, and empty samples for both streams."""
    k = torch.tensor([[[8.0, 0.0, w / 2], [0.0, 8.0, h / 2], [0.0, 0.0, 1.0]]])
    t = torch.linspace(0.5, 2.0, n + 1)[:-1][None]
    batch = {"t": t, "up": torch.tensor([[0.0, -1.0, 0.0]])}
    for s in ("fine", "coarse"):
        batch[f"{s}_samples"] = torch.zeros(1, h, w, n, 4)
        batch[f"{s}_K"] = k.clone()
    return batch


def test_sample_volume_reads_the_sample_at_its_pixel_centre_and_depth():
    from nerflocbench.model.crop import sample_volume
    batch = _volume_batch()
    i, j, k = 7, 3, 9
    batch["fine_samples"][0, i, j, k] = torch.tensor([0.2, 0.4, 0.6, 50.0])
    t = batch["t"][0]
    dt = float(t[1] - t[0])
    kmat = batch["fine_K"][0]
    z = float(t[k])
    x = (j + 0.5 - float(kmat[0, 2])) / float(kmat[0, 0]) * z
    y = (i + 0.5 - float(kmat[1, 2])) / float(kmat[1, 1]) * z
    pts = torch.tensor([[[x, y, z],            # the sample itself
                         [x * (1 + 0.5 * dt / z), y * (1 + 0.5 * dt / z), z + 0.5 * dt],  # half way
                         [x, y, -z],            # behind the camera
                         [x, y, 10.0]]])        # beyond the range
    out = sample_volume(batch, "fine", pts)[0]
    alpha = 1.0 - math.exp(-50.0 * dt)
    assert torch.allclose(out[0], torch.tensor([0.2, 0.4, 0.6, alpha]), atol=1e-5)
    assert torch.allclose(out[1], 0.5 * torch.tensor([0.2, 0.4, 0.6, alpha]), atol=1e-5)
    assert torch.equal(out[2], torch.zeros(4)) and torch.equal(out[3], torch.zeros(4))


def test_crop_cascade_reads_each_streams_volume_once_with_the_same_result():
    """The cascade computes every stream's opacity volume once for all its steps; each step
    reading its own gives the same boxes and logits, bit for bit."""
    from nerflocbench.model import crop
    torch.manual_seed(0)
    batch = _volume_batch()
    for s in ("fine", "coarse"):
        batch[f"{s}_samples"] = torch.rand_like(batch[f"{s}_samples"]) * 20.0
    cascade = crop.CropCascade(("fine", "coarse"), 9, res=4, steps=3, top=2, hidden=16,
                               classify=True)
    for p in cascade.parameters():                 # an untrained last layer barely moves boxes
        torch.nn.init.normal_(p, std=0.3)
    unit = torch.tensor([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)],
                        dtype=torch.float32)
    # three 0.2 m boxes about the normalised origin (the middle of the sampled depths)
    corners = (0.1 * unit)[None, None] + torch.randn(1, 3, 1, 3) * 0.05
    logits = torch.randn(1, 3, 10)
    calls = []
    real = crop.stream_volume
    def counted(*a, **k):
        calls.append(a[1])
        return real(*a, **k)
    crop.stream_volume = counted
    try:
        got, got_logits, aux = cascade(corners, logits, batch)
        assert sorted(calls) == ["coarse", "fine"]
        own_c, own_l = corners, logits
        for step in cascade:                       # every step computing its own volumes
            own_c, own_l = crop.refine_top(step, own_c, own_l, batch, cascade.top)
    finally:
        crop.stream_volume = real
    assert len(calls) == 2 + 2 * 3
    assert torch.equal(got, own_c) and torch.equal(got_logits, own_l)
    assert not torch.equal(got, corners) and len(aux) == 3
    step0 = cascade[0].crop(corners, batch)[-1].reshape(1, -1, 3)
    assert float(crop.sample_volume(batch, "fine", step0, alpha_only=True).mean()) > 0.1


def test_crop_refiner_reads_a_gravity_aligned_cube_and_returns_upright_boxes():
    from nerflocbench.model.crop import CropRefiner
    from nerflocbench.detection.frame import denormalise
    from nerflocbench.geometry.boxes import box_axes
    torch.manual_seed(0)
    batch = _volume_batch()
    batch["up"] = torch.nn.functional.normalize(torch.tensor([[0.1, -0.9, 0.3]]), dim=-1)
    batch["fine_samples"].uniform_(0.0, 1.0)
    ref = CropRefiner(("fine", "coarse"), num_classes=9, res=4, scale=1.3, min_half_m=0.15)
    rot = upright_rotation(torch.randn(1, 3, 2), batch["up"][:, None].expand(-1, 3, -1))
    sizes = torch.tensor([[0.1, 0.2, 0.15], [0.5, 0.2, 0.1], [0.05, 0.05, 0.05]])
    corners = (UNIT[None, None] * sizes[None, :, None]) @ rot.transpose(-1, -2) \
        + torch.tensor([0.05, -0.1, 0.1])
    centre, frame, crop, half_m, pts = ref.crop(corners, batch)
    # the cube: centred on the box, sides along e1 (camera x made horizontal), up, e2
    up = batch["up"][0]
    assert torch.allclose(frame[0, 1], up, atol=1e-6)
    ex = torch.tensor([1.0, 0.0, 0.0])
    assert abs(float(frame[0, 0] @ up)) < 1e-6 and float(frame[0, 0, 0]) > 0.9
    assert abs(float(frame[0, 0] @ torch.linalg.cross(ex, up))) < 1e-6   # in the (x, up) plane
    assert torch.allclose(frame[0] @ frame[0].T, torch.eye(3), atol=1e-6)
    scale = float(batch["t"][0, -1] - batch["t"][0, 0])   # metres per normalised unit
    # half side: 1.3 x the largest half size, at least 0.15 m
    expect = torch.clamp(1.3 * sizes.amax(-1) / 2 * scale, min=0.15)
    assert torch.allclose(half_m[0], expect, atol=1e-6)
    c_m = denormalise(centre, batch["t"])
    assert torch.allclose(pts.mean(2), c_m, atol=1e-5)
    span = (pts[0] - c_m[0][:, None]) @ frame[0].T        # in (e1, up, e2)
    assert torch.allclose(span.abs().amax(1), (expect * 3 / 4)[:, None].expand(-1, 3), atol=1e-5)
    out, dlogits = ref(corners, torch.full((1, 3, 9), 1.0 / 9), batch)
    assert dlogits is None
    c, axes, half = box_axes(out)
    assert torch.allclose(axes @ axes.transpose(-1, -2), torch.eye(3).expand(1, 3, 3, 3),
                          atol=1e-5)
    assert torch.allclose(axes[0, :, 1], up.expand(3, 3), atol=1e-5)   # upright boxes
    assert torch.allclose(c, centre, atol=0.05)            # starts near the box it was given


def test_rotation_term_sees_a_wrong_yaw_and_not_a_symmetric_twin():
    from nerflocbench.geometry.boxes import box_axes
    up = torch.tensor([[0.0, -1.0, 0.0]])
    def upright(deg, size=(0.3, 0.2, 0.1)):
        a = torch.tensor([[[math.cos(math.radians(deg)), math.sin(math.radians(deg))]]])
        r = upright_rotation(a, up[:, None])[0, 0]
        return (UNIT * torch.tensor(size)) @ r.T + torch.tensor([0.0, 0.0, 0.5])
    gt = upright(10.0)
    tgt = [{"labels": torch.tensor([1]), "corners": gt[None]}]
    logits = torch.zeros(1, 1, 10)
    crit = SetCriterion(weight_rot=1.0)
    assert crit({"logits": logits, "corners": upright(190.0)[None, None]},
                tgt)["loss_rot"].item() < 1e-5              # the 180-degree twin
    wrong = crit({"logits": logits, "corners": upright(40.0)[None, None]}, tgt)
    assert wrong["loss_rot"].item() > 0.1
    assert "loss_rot" not in SetCriterion()({"logits": logits, "corners": gt[None, None]}, tgt)
    assert box_axes(gt)[1].shape == (3, 3)


def test_crop_refined_network_trains_every_stage():
    torch.manual_seed(0)
    model = NeRFLoc(_spatial(decoder="dense", metric_sizes=True, upright=True, crop_refine=3,
                             crop_steps=2, up=True, crop_classify=True, crop_top=5))
    batch = fake_batch(2)
    batch["up"] = torch.tensor([[0.0, -1.0, 0.0], [0.0, -0.8, 0.6]])
    out = model(batch)
    assert len(out["aux_corners"]) == 2 and out["corners"].shape == out["aux_corners"][0].shape
    tgt = [{"labels": torch.tensor([1]), "corners": out["anchors"][b, :1, None] + 0.05 * UNIT}
           for b in range(2)]
    crit = SetCriterion()
    loss = crit(out, tgt)["loss"]
    no_aux = crit({k: v for k, v in out.items() if k != "aux_corners"}, tgt)["loss"]
    assert loss.item() > no_aux.item()           # the earlier stages are trained too
    loss.backward()
    assert not [n for n, p in model.named_parameters() if p.grad is None]
    # the refinement reads the samples: without X there is no second stage
    assert not hasattr(NeRFLoc(_spatial(decoder="dense", modality="C+D", crop_refine=3)),
                       "refiners")
