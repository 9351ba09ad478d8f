# NeRFLocBench shard schema: one HDF5 file per clip.
# Loaded by the writer (nerflocbench.dataset.shards.write_shard), the reader (open_shard) and
# `nerflocbench validate`. Bump schema_version on ANY change to this file.
#
# Dimensions: V views, O objects, H x W rays per view (portrait), N samples per ray.
# Conventions: cameras OpenCV (x right, y down, z forward); boxes as 9 keypoints (centre, then the
# 8 corners in Objectron order); metres; sigma per metre; pixel centres at +0.5.
# Version 2: per-view sample depths (views/{stream}/t is [V, N]), views/up, sample_spacing and
# fit_iterations attributes. Version 1 shards are refused with a message to rebuild.
schema_version: 2
name: nerflocbench-shard

streams: [fine, coarse]

attributes:
  schema_version: {type: int, doc: "version of this schema the file was written with"}
  toolkit_version: {type: str, doc: "nerflocbench version that wrote the file"}
  clip_id: {type: str, doc: "clip id, e.g. chair/batch-24/33"}
  nerf_psnr_heldout: {type: float, doc: "held-out PSNR of the clip's fitted NeRF, dB"}
  config_hash: {type: str, doc: "sha256 of the build configuration (preset and options) as canonical JSON"}
  near: {type: float, doc: "nearest sample depth z over all views (metres)"}
  far: {type: float, doc: "far end of the last segment over all views (metres)"}
  sample_spacing: {type: float, doc: "mean spacing of the sample depths t over the views, metres"}
  fit_iterations: {type: int, doc: "training iterations of the clip's NeRF fit"}
  classes: {type: str_list, doc: "class list; the nine Objectron classes in alphabetical order first"}
  conventions: {type: str, doc: "JSON text naming the camera, box and unit conventions"}
  coarse_focal_divisor: {type: float, doc: "delta: the coarse camera's focal length is f / delta"}
  sigma_max: {type: float, doc: "sigma was clamped to [0, sigma_max] before storing as float16"}

# Datasets: path -> shape (symbols or integers), dtype, doc. `{stream}` expands to each stream.
datasets:
  views/frame_index: {shape: [V], dtype: int32, doc: "index of the clip frame whose pose the view uses"}
  views/cam_to_world: {shape: [V, 4, 4], dtype: float64, doc: "OpenCV camera -> world, metres"}
  views/is_novel: {shape: [V], dtype: uint8, doc: "1 for a jittered novel pose, 0 for a clip frame's pose"}
  "views/{stream}/K": {shape: [V, 3, 3], dtype: float64, doc: "intrinsics in pixels of the H x W view"}
  "views/{stream}/samples": {shape: [V, H, W, N, 4], dtype: float16, doc: "rgb in [0,1] and sigma (1/m) at camera depths t"}
  "views/{stream}/rgb": {shape: [V, H, W, 3], dtype: uint8, doc: "the field's full colour render (with background)"}
  "views/{stream}/depth": {shape: [V, H, W], dtype: float32, doc: "D = sum_k T_k (1 - exp(-sigma_k delta_k)) t_k, metres (not divided by opacity)"}
  "views/{stream}/opacity": {shape: [V, H, W], dtype: float32, doc: "A = sum_k T_k (1 - exp(-sigma_k delta_k))"}
  "views/{stream}/t": {shape: [V, N], dtype: float32, doc: "per view, sample camera depths z, metres, equally spaced over the view's range (the same for both streams)"}
  views/up: {shape: [V, 3], dtype: float32, doc: "the capture's up direction (against gravity) in the view's camera frame, unit"}
  views/gt_corners: {shape: [V, O, 9, 3], dtype: float32, doc: "ground-truth keypoints in the view's camera frame, metres, Objectron order"}
  views/gt_visibility: {shape: [V, O], dtype: float32, doc: "fraction of the 8 corners in front of the camera and inside the fine image"}
  objects/category: {shape: [O], dtype: str, doc: "class name of each object"}
  objects/category_id: {shape: [O], dtype: int32, doc: "index into the classes attribute"}
  objects/instance_id: {shape: [O], dtype: int32, doc: "the clip's object id"}
  objects/scale: {shape: [O, 3], dtype: float32, doc: "full box sizes, metres"}
