"""Bounds on a network's dimensions, checked before anything is allocated.

A checkpoint is read with ``torch.load(weights_only=True)``: no code of a stranger runs, but
its ``config`` still says how large a network to build, and a crafted one (``d_model`` of a
million, a view of 10^5 x 10^5 rays) makes the constructor ask for tens of gigabytes before
loading the weights would fail. Two checks keep that from happening:

- :func:`check_dimensions`: every integer dimension a method reads (its model options and the
  benchmark's ``info``) must be an integer within :data:`DIMENSION_LIMITS`. The network
  constructors (``model/``, ``baselines/``) call it first, so an asked size is refused
  whatever the caller; ``load_checkpoint`` calls it naming the file.
- :func:`check_network_size`: the network is built on PyTorch's ``meta`` device (shapes, no
  memory) and its parameter and buffer elements counted against :data:`MAX_ELEMENTS`; each
  option may be within bounds while their product is not (a depth-slice tokenizer's input
  layer is H x W x 4 wide).

The limits are far above the presets' and the paper's (d_model 256, feed-forward 1024,
4 + 4 layers, 100 queries, 64 samples of 240 x 180 rays; the largest preset network has about
14 million parameters), and far below what would exhaust a machine.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

from .errors import NerfLocBenchError

__all__ = ["DIMENSION_LIMITS", "MAX_LIST_LENGTH", "MAX_ELEMENTS", "check_dimensions",
           "check_network_size"]

#: Integer dimension -> (least, most) value a network may be built with. Model options
#: (every method's that are sizes or counts) and the benchmark ``info`` a checkpoint
#: stores (``num_samples``, ``height``, ``width``, ``num_classes``).
DIMENSION_LIMITS: dict[str, tuple[int, int]] = {
    # transformer sizes
    "d_model": (1, 8192),
    "num_heads": (1, 256),
    "enc_layers": (0, 64),
    "dec_layers": (0, 64),
    "ff_dim": (1, 32768),
    "proj_hidden": (1, 8192),
    "num_queries": (1, 10000),
    # tokens
    "patch": (1, 1024),
    "depth_group": (1, 4096),
    "slice_pool": (1, 4096),
    # the crop stage (crop_refine^3 samples per refined box)
    "crop_refine": (0, 64),
    "crop_steps": (0, 16),
    "crop_top": (1, 10000),
    # baselines
    "channels": (1, 8192),
    "num_points": (1, 1_000_000),
    "top_k_factor": (1, 1024),
    "sa_points": (1, 1_000_000),
    "sa_samples": (1, 4096),
    "fit_iters": (0, 10000),
    # the benchmark's views
    "num_samples": (1, 4096),
    "height": (1, 16384),
    "width": (1, 16384),
    "num_classes": (1, 10000),
}
#: Most entries of a list-valued dimension (``channels``: one per convolution stage).
MAX_LIST_LENGTH = 64
#: Most parameter and buffer elements a network may have: 1e9 float32 values are 4 GB, some
#: 70 times the largest preset network.
MAX_ELEMENTS = 1_000_000_000


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def check_dimensions(values: Mapping[str, Any], where: str = "model options") -> None:
    """Refuse, in one line starting with ``where``, a dimension of ``values`` (a method's
    options, a benchmark's ``info``, or both merged) that :data:`DIMENSION_LIMITS` bounds
    and that is not an integer in its range (a list for ``channels``: each entry). Keys
    the table does not name are left to their readers.

    Raises:
        NerfLocBenchError: ``<where>: <name> = <value> is outside <lo>..<hi> ...``.
    """
    for name, (lo, hi) in DIMENSION_LIMITS.items():
        if name not in values or values[name] is None:
            continue
        v = values[name]
        items = v if isinstance(v, (list, tuple)) else [v]
        if isinstance(v, (list, tuple)) and not 0 < len(v) <= MAX_LIST_LENGTH:
            raise NerfLocBenchError(f"{where}: {name} has {len(v)} entries; it takes 1 to "
                                    f"{MAX_LIST_LENGTH}")
        for x in items:
            if not _is_int(x):
                raise NerfLocBenchError(f"{where}: {name} = {_show(v)} is not an integer")
            if not lo <= x <= hi:
                raise NerfLocBenchError(f"{where}: {name} = {_show(v)} is outside its limits "
                                        f"{lo}..{hi} (nerflocbench.limits.DIMENSION_LIMITS)")


def _show(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def check_network_size(build: Callable[[], Any], where: str = "model options",
                       weights: Mapping[str, Any] | None = None,
                       network: str = "the") -> None:
    """Build the network ``build()`` returns on PyTorch's ``meta`` device (shapes only, no
    memory, no random numbers drawn) and refuse it, in one line starting with ``where``,
    when its parameters and buffers hold more than :data:`MAX_ELEMENTS` elements, or, given
    the ``weights`` to be loaded (a state dict), when a tensor it would allocate has another
    shape than the stored one (the weights of another network, ``network`` its name: loading
    them would fail only after the allocation, which the stored tensors, read from the file,
    bound otherwise).

    A network whose constructor cannot run on the meta device (it reads a value of a tensor
    it made) is not counted: :func:`check_dimensions` still bounds its options.

    Raises:
        NerfLocBenchError: the count, or the first tensor whose shape differs.
    """
    import torch
    try:
        with torch.device("meta"):
            net = build()
    except NerfLocBenchError:
        raise
    except RuntimeError as exc:   # (NotImplementedError too: an operator without meta kernel)
        if "meta" in str(exc).lower():   # e.g. Tensor.item() on a meta tensor: cannot count
            return
        raise
    count = sum(t.numel() for t in net.parameters()) + sum(t.numel() for t in net.buffers())
    if count > MAX_ELEMENTS:
        raise NerfLocBenchError(f"{where}: its configuration asks for a network of {count:,} "
                                f"parameter and buffer elements, over the limit of "
                                f"{MAX_ELEMENTS:,} (nerflocbench.limits.MAX_ELEMENTS)")
    if weights is None:
        return
    for name, tensor in net.state_dict().items():
        stored = weights.get(name)
        if stored is None or not hasattr(stored, "shape"):
            continue   # missing weights: loading says which
        if tuple(stored.shape) != tuple(tensor.shape):
            raise NerfLocBenchError(f"{where}: its weights do not fit this toolkit's "
                                    f"{network} network: {name} holds {tuple(stored.shape)}, "
                                    f"its configuration asks for {tuple(tensor.shape)} "
                                    f"(another version's weights, or an edited configuration)")
