"""How far the target centroid's depth lies beyond the LRF return (`LRF_CENTROID_OFFSET_M` in
`tmf_nostd::pipeline_geometry`): over the frames of simulator shards with a valid, non-outlier
return, the mean and spread of `c_z − r` (`c` the centroid in the camera frame, `r` the range).

    python training/lrf_offset.py data/fusion/val [more shard directories]
"""
from __future__ import annotations

import glob
import os
import sys

import numpy as np
from safetensors.numpy import load_file


def main():
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    for path in sys.argv[1:]:
        shards = [load_file(f) for f in sorted(glob.glob(os.path.join(path, "shard-*.safetensors")))]
        if not shards:
            raise SystemExit(f"no shards in {path}")
        cat = {k: np.concatenate([s[k] for s in shards]) for k in ("centroid_c", "range_m", "range_valid", "outlier")}
        ok = cat["range_valid"].astype(bool) & ~cat["outlier"].astype(bool)
        dz = cat["centroid_c"][ok, 2] - cat["range_m"][ok]
        p5, p95 = np.percentile(dz, [5, 95])
        print(f"{path}: {ok.sum()} of {len(ok)} frames with a valid non-outlier return; "
              f"c_z - r = {dz.mean():.3f} ± {dz.std():.3f} m (p5 {p5:.3f}, p95 {p95:.3f})")


if __name__ == "__main__":
    main()
