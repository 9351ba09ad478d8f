# Named selections for benchmarks/selection.py: each trains its variants on one bench (the
# tiny preset unless said, `epochs` epochs, training seed `seed`), scores each variant's
# best.pt (the best val Average) on val and on test-scenes, and CHOOSES THE VARIANT BY ITS
# VAL AVERAGE; test-scenes is printed beside it for the record, never used to choose.
# A variant is a name and the overrides that make it: `model` (options the method reads,
# TrainConfig.model_overrides), `train` (TrainOptions fields, TrainConfig.train_overrides),
# and optionally its own `epochs`. A selection's own `model` / `train` overrides apply to each
# of its variants first: the defaults it was made with, where a later selection changed them.
# The first variant of a selection is the default of the time it was made.

nerfloc-crop:
  about: NeRF-Loc's crop cascade (its crop_steps in the tiny preset, and crop_min_next); this
    selection chose 3 steps, the tiny preset's NeRF-Loc value since (4 before); made with
    depth groups of 16 samples, before nerfloc-design chose 8
  method: nerfloc
  epochs: 60
  seed: 0
  model: {depth_group: 16}
  variants:
    - {name: "3 steps (the tiny default, chosen here)"}
    - {name: "4 steps, cubes >= 0.10 m after the first (the default before)",
       model: {crop_steps: 4}}
    - {name: "2 steps", model: {crop_steps: 2}}
    - {name: "4 steps, cubes >= 0.15 m throughout", model: {crop_steps: 4, crop_min_next: 0.15}}

nerfloc-design:
  about: NeRF-Loc's main design choices (made on test-scenes before issue 26), each variant
    one choice of the tiny default undone or changed, chosen again on val (after nerfloc-crop);
    this selection chose depth groups of 8 samples, the tiny preset's NeRF-Loc value since
    (16 before, kept below as the selection's own override)
  method: nerfloc
  epochs: 60
  seed: 0
  model: {depth_group: 16}
  variants:
    - {name: "the tiny default then (dense decoder, metric upright boxes, depth groups of 16, 3 crop steps, size term)"}
    - {name: "12 learned queries instead of the dense decoder", model: {decoder: queries}}
    - {name: "depth groups of 8 samples (chosen here)", model: {depth_group: 8}}
    - {name: "no size term in the criterion", train: {weight_size: 0.0}}
    - {name: "the crop steps keep the first stage's classes", model: {crop_classify: false}}
    - {name: "cubes >= 0.15 m after the first crop step", model: {crop_min_next: 0.15}}

nerfloc-paper:
  about: the paper's design at the tiny size (learned queries, Hungarian matching, corner
    head, depth slices, no crop cascade), its loss and its number of queries
  method: nerfloc-paper
  epochs: 60
  seed: 0
  variants:
    - {name: "12 queries, the tiny preset's criterion (rotation and size terms)"}
    - {name: "12 queries, the paper's criterion (IoU + L1 + CE only)",
       train: {weight_rot: 0.0, weight_size: 0.0}}
    - {name: "24 queries", model: {num_queries: 24}}
    - {name: "12 queries, lr 5e-4", train: {lr: 0.0005}}
    - {name: "12 queries, 200 epochs (the tiny preset's own count)", epochs: 200}

baselines-crop:
  about: the shared crop stage for the baselines (on, the default, or off)
  method: detr3d
  epochs: 60
  seed: 0
  variants:
    - {name: "DETR3D-style with the crop stage (the default)"}
    - {name: "DETR3D-style without it", model: {crop_refine: 0}}

# The baselines' crop cascade: the preset's shared 4 steps came from NeRF-Loc's test-chosen
# tuning; each baseline chooses its own count on val.
3detr-crop:
  about: 3DETR-style's crop cascade steps (the tiny preset's shared crop_steps)
  method: 3detr
  epochs: 60
  seed: 0
  variants:
    - {name: "4 steps (the tiny default)"}
    - {name: "3 steps", model: {crop_steps: 3}}

cdpn-crop:
  about: CDPN-style's crop cascade steps (the tiny preset's shared crop_steps)
  method: cdpn
  epochs: 60
  seed: 0
  variants:
    - {name: "4 steps (the tiny default)"}
    - {name: "3 steps", model: {crop_steps: 3}}

detr3d-crop:
  about: DETR3D-style's crop cascade steps (the tiny preset's shared crop_steps)
  method: detr3d
  epochs: 60
  seed: 0
  variants:
    - {name: "4 steps (the tiny default)"}
    - {name: "3 steps", model: {crop_steps: 3}}

# The hard suite (demo --suite hard), on the bench of its chosen train split (27 clips, 20
# epochs: benchmarks/train_clips.py --suite hard): objects lying on a side are, as point
# sets, upright boxes with their sizes exchanged, which the criterion's default corner
# orders (a box's own symmetries) do not let an upright head describe.
hard-box-orders:
  about: the set criterion's corner orders on the hard suite (TrainOptions.box_orders) for
    NeRF-Loc, whose upright head can describe a lying box only in another corner order
  method: nerfloc
  epochs: 20
  seed: 0
  variants:
    - {name: "a box's own symmetries (the tiny default)"}
    - {name: "every labelling of its eight points (rotations)", train: {box_orders: rotations}}
