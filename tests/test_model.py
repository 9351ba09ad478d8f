"""NeRF-Loc network: shapes per modality / stream / fusion / head, per-view attention."""

import pytest
import torch
from torch import nn

from nerflocbench.model import NeRFLoc, NeRFLocConfig, PatchTokenizer, pixel_features
from nerflocbench.model.tokens import SliceTokenizer, ray_directions

torch.set_num_threads(1)

H, W, N = 10, 7, 6  # W not divisible by the patch: padding path


def small_cfg(**kw):
    """A small network for the fake batches below, which carry no ``up`` (NeRFLocConfig's
    default, the paper preset's, encodes it: ``up=True`` asks for it)."""
    base = dict(d_model=32, num_heads=4, enc_layers=2, dec_layers=2, ff_dim=64, dropout=0.0,
                proj_hidden=32, num_queries=5, patch=3, slice_pool=2, num_samples=N, height=H,
                width=W, up=False)
    base.update(kw)
    return NeRFLocConfig(**base)


def fake_batch(b=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    batch = {"t": torch.linspace(0.5, 3.0, N).repeat(b, 1)}
    k = torch.tensor([[8.0, 0, W / 2], [0, 8.0, H / 2], [0, 0, 1]])
    for s in ("fine", "coarse"):
        samples = torch.rand(b, H, W, N, 4, generator=g)
        samples[..., 3] *= 50
        batch[f"{s}_samples"] = samples
        batch[f"{s}_rgb"] = torch.rand(b, H, W, 3, generator=g)
        batch[f"{s}_depth"] = torch.rand(b, H, W, generator=g) * 3
        batch[f"{s}_opacity"] = torch.rand(b, H, W, generator=g)
        batch[f"{s}_K"] = k.repeat(b, 1, 1) / torch.tensor([[1.5], [1.5], [1.0]]) \
            if s == "coarse" else k.repeat(b, 1, 1)
    return batch


def select(batch, idx):
    return {k: v[idx] for k, v in batch.items()}


@pytest.mark.parametrize("modality", ["X", "C", "D", "X+C", "X+D", "C+D", "X+C+D"])
@pytest.mark.parametrize("tokens", ["auto", "patch"])
def test_every_modality(modality, tokens):
    torch.manual_seed(0)
    model = NeRFLoc(small_cfg(modality=modality, tokens=tokens))
    assert model.token_kind == ("slice" if tokens == "auto" and "X" in modality else "patch")
    batch = fake_batch()
    if "X" not in modality:  # the dataset does not load what the modality leaves out
        batch = {k: v for k, v in batch.items() if not k.endswith("_samples")}
    out = model(batch)
    assert out["logits"].shape == (3, 5, 10)
    assert out["corners"].shape == (3, 5, 8, 3)
    assert torch.isfinite(out["corners"]).all()


@pytest.mark.parametrize("streams,fusion,head,tokens", [("both", "attention", "corners", "slice"),
                                                        ("both", "mlp", "corners", "slice"),
                                                        ("both", "mlp", "corners", "patch"),
                                                        ("fine", "attention", "box", "slice"),
                                                        ("coarse", "mlp", "box", "patch"),
                                                        ("both", "attention", "box", "patch")])
def test_variants_and_all_parameters_get_gradients(streams, fusion, head, tokens):
    torch.manual_seed(0)
    model = NeRFLoc(small_cfg(streams=streams, fusion=fusion, head=head, tokens=tokens))
    batch = fake_batch(2)
    if streams != "both":  # only the used stream is loaded
        drop = "coarse" if streams == "fine" else "fine"
        batch = {k: v for k, v in batch.items() if not k.startswith(drop)}
    out = model(batch)
    (out["logits"].sum() + out["corners"].sum()).backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None]
    assert not missing  # DDP needs every parameter in the graph
    assert model.required_streams == {"both": ("fine", "coarse"), "fine": ("fine",),
                                      "coarse": ("coarse",)}[streams]


def test_bad_options_raise():
    with pytest.raises(ValueError):
        NeRFLoc(small_cfg(fusion="sum"))
    with pytest.raises(ValueError):
        NeRFLoc(small_cfg(streams="both!"))
    with pytest.raises(Exception):
        NeRFLoc(small_cfg(modality="X+Y"))


def test_all_attention_is_batch_first():
    model = NeRFLoc(small_cfg())
    mhas = [m for m in model.modules() if isinstance(m, nn.MultiheadAttention)]
    assert len(mhas) == 2 * 2 + 1 + 2 * 2  # 2 enc layers x 2 streams, fusion, 2 dec x 2
    assert all(m.batch_first for m in mhas)


@pytest.mark.parametrize("fusion,head,tokens", [("attention", "corners", "slice"),
                                                ("mlp", "box", "slice"),
                                                ("attention", "corners", "patch")])
def test_views_do_not_interact(fusion, head, tokens):
    """Altering / permuting the other views of a batch leaves a view's output unchanged
    (attention runs over the tokens of one view, never across the batch)."""
    torch.manual_seed(0)
    model = NeRFLoc(small_cfg(fusion=fusion, head=head, tokens=tokens)).eval()
    batch = fake_batch(3)
    with torch.no_grad():
        ref = model(batch)
        altered = {k: v.clone() for k, v in batch.items()}
        for k in altered:
            if k != "t" and not k.endswith("_K"):
                altered[k][1:] = altered[k][1:].flip(1) * 0.5
        alt = model(altered)
        perm = model(select(batch, torch.tensor([2, 0, 1])))
        alone = model(select(batch, torch.tensor([0])))
    for out in (alt, alone):
        torch.testing.assert_close(out["corners"][0], ref["corners"][0], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(out["logits"][0], ref["logits"][0], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(perm["corners"][1], ref["corners"][0], atol=1e-5, rtol=1e-5)
    assert not torch.allclose(alt["corners"][1], ref["corners"][1])  # view 1 did change


def test_views_do_not_interact_in_training_mode():
    torch.manual_seed(0)
    model = NeRFLoc(small_cfg(dropout=0.0)).train()
    batch = fake_batch(2)
    ref = model(batch)
    altered = {k: v.clone() for k, v in batch.items()}
    altered["fine_samples"][1] = 0.0
    alt = model(altered)
    torch.testing.assert_close(alt["corners"][0], ref["corners"][0], atol=1e-5, rtol=1e-5)


def test_patch_tokens_layout():
    tok = PatchTokenizer("fine", ("X", "C", "D"), N, patch=3, d_model=16, hidden=16)
    batch = fake_batch(2)
    f = pixel_features(batch, "fine", ("X", "C", "D"))
    assert f.shape == (2, H, W, 4 * N + 3 + 2)
    assert float(f[..., 3:4 * N:4].max()) <= 1.0  # alphas, not raw sigma
    assert tok(batch).shape == (2, 4 * 3, 16)     # ceil(10/3) x ceil(7/3)
    # a change inside one patch changes only that patch's token
    alt = {k: v.clone() for k, v in batch.items()}
    alt["fine_rgb"][0, 0, 0] += 0.5                # pixel (0, 0): patch 0
    d = (tok(alt) - tok(batch)).abs().sum(-1)
    assert d[0, 0] > 0 and torch.all(d[0, 1:] == 0) and torch.all(d[1] == 0)


def test_ray_directions_from_k():
    k = torch.tensor([[[10.0, 0, 5.0], [0, 20.0, 8.0], [0, 0, 1]]])
    d = ray_directions(k, rows=2, cols=3, step=4)
    # cell (1, 2) centre at pixel (u, v) = (10, 6)
    assert torch.allclose(d[0, 1, 2], torch.tensor([(10 - 5) / 10.0, (6 - 8) / 20.0]))


def test_slice_tokens():
    tok = SliceTokenizer("fine", ("X", "C"), N, H, W, pool=2, d_model=16, hidden=16)
    batch = fake_batch(2)
    assert tok(batch).shape == (2, N + 1, 16)
    # a change at one depth of one ray changes only that depth's token (and no image token)
    alt = {k: v.clone() for k, v in batch.items()}
    alt["fine_samples"][0, 3, 2, 4, 0] += 0.5
    d = (tok(alt) - tok(batch)).abs().sum(-1)
    assert d[0, 4] > 0 and torch.all(d[0, :4] == 0) and torch.all(d[0, 5:] == 0)
    assert torch.all(d[1] == 0)
    with pytest.raises(ValueError, match="need the samples"):
        SliceTokenizer("fine", ("C",), N, H, W, pool=2, d_model=16, hidden=16)
    torch.manual_seed(0)
    out = NeRFLoc(small_cfg(tokens="slice", slice_pool=2))(fake_batch(2))
    assert out["corners"].shape == (2, 5, 8, 3)


# ------------------------------------------------------------------- spatial tokens
@pytest.mark.parametrize("modality", ["X", "X+C+D"])
@pytest.mark.parametrize("streams", ["both", "coarse"])
def test_spatial_tokens_shapes(modality, streams):
    torch.manual_seed(0)
    model = NeRFLoc(small_cfg(modality=modality, tokens="spatial", depth_group=4, streams=streams,
                              up=True))
    batch = fake_batch()
    batch["up"] = torch.tensor([0.0, -0.9, 0.3]).repeat(3, 1)
    out = model(batch)
    assert out["logits"].shape == (3, 5, 10) and out["corners"].shape == (3, 5, 8, 3)
    tok = model.tokenizers[model.streams[0]]
    assert tok.positions.shape == (3, 4 * 3 * 2, 3)       # ceil(10/3) x ceil(7/3) x ceil(6/4)
    with pytest.raises(ValueError, match="'up'"):
        model({k: v for k, v in batch.items() if k != "up"})


def test_spatial_cell_centres_and_equivariant_features():
    """A cell's position is its centre ray at the mean depth of its samples (normalised
    frame); the same content in another cell gives the same content feature."""
    from nerflocbench.model.tokens import SpatialTokenizer
    from nerflocbench.detection.frame import normalise
    torch.manual_seed(0)
    tok = SpatialTokenizer("fine", ("X",), N, 3, 4, 16, 16)
    batch = fake_batch(b=1)
    batch["fine_samples"].zero_()
    blob = torch.rand(3, 3, 4, 4, generator=torch.Generator().manual_seed(1))
    batch["fine_samples"][0, 0:3, 0:3, 0:4] = blob         # cell (0, 0, 0)
    batch["fine_samples"][0, 3:6, 3:6, 0:4] = blob         # cell (1, 1, 0): same content
    tokens = tok(batch)
    k, t = batch["fine_K"][0], batch["t"]
    # cell (row 1, col 2, slab 0): pixels rows 3..5, cols 6..8 -> centre (7.5, 4.5); z mean t[0:4]
    z = t[0, :4].mean()
    want = torch.stack([(7.5 - k[0, 2]) / k[0, 0] * z, (4.5 - k[1, 2]) / k[1, 1] * z, z])
    idx = (1 * 3 + 2) * 2 + 0
    torch.testing.assert_close(tok.positions[0, idx], normalise(want[None, None], t)[0, 0])
    # content only (positions aside): the same content gives the same feature in either cell
    from nerflocbench.model.tokens import fourier
    content = tokens - tok.pos(fourier(tok.positions, tok.num_freqs))
    a, b, empty = 0, (1 * 3 + 1) * 2, 1
    torch.testing.assert_close(content[0, a], content[0, b])
    assert not torch.allclose(content[0, a], content[0, empty])
