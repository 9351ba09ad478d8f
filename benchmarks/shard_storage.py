"""Storage choices for shard samples, measured on a real shard: size and read speed of the
``samples`` of one stream stored uncompressed, with LZF, and with gzip levels 1 and 4
(one chunk per view).

    python benchmarks/shard_storage.py SHARD.h5
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import h5py


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("shard", type=Path)
    ap.add_argument("--stream", default="fine")
    args = ap.parse_args()
    with h5py.File(args.shard, "r") as f:
        data = f[f"views/{args.stream}/samples"][()]
    v = data.shape[0]
    raw = data.nbytes
    print(f"samples {data.shape} {data.dtype}: {raw / 2**20:.1f} MiB raw, "
          f"{(data[..., 3] == 0).mean() * 100:.1f}% of samples have sigma 0")
    options = [("none", {}), ("lzf", {"compression": "lzf"}),
               ("gzip-1", {"compression": "gzip", "compression_opts": 1}),
               ("gzip-4", {"compression": "gzip", "compression_opts": 4})]
    with tempfile.TemporaryDirectory() as tmp:
        for name, kw in options:
            path = Path(tmp) / f"{name}.h5"
            t0 = time.perf_counter()
            with h5py.File(path, "w") as f:
                f.create_dataset("s", data=data, chunks=(1,) + data.shape[1:], **kw)
            write = time.perf_counter() - t0
            size = os.path.getsize(path)
            best = float("inf")
            for _ in range(2):
                t0 = time.perf_counter()
                with h5py.File(path, "r") as f:
                    for i in range(v):
                        f["s"][i]
                best = min(best, time.perf_counter() - t0)
            print(f"{name:7s} size {size / 2**20:7.1f} MiB ({size / raw * 100:5.1f}%), "
                  f"write {write:5.2f} s, read {v / best:7.1f} views/s")


if __name__ == "__main__":
    main()
