"""Dense predictions: anchor assignment, duplicate suppression, upright boxes, NeRF-Loc's
dense decoder and metric class sizes."""

import math

import pytest
import torch

from nerflocbench.geometry.boxes import UNIT_BOX_KEYPOINTS
from nerflocbench.model import NeRFLoc
from nerflocbench.model.heads import BoxHead, upright_rotation
from nerflocbench.training.detections import decode, suppress_duplicates
from nerflocbench.training.losses import SetCriterion
from nerflocbench.training.matcher import anchor_match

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
