"""The inputs of scripts/bench-anchors.sh, written into the folder given: 4000 x 4000
map_server maps with 2% and with 0.01% of their cells obstacles at random (seed 42), the whole
760 x 760 shopping_mall map and a 200 x 200 window of it around its centre (a local costmap's
size), and a run log of 2 000 planner calls across the large map in MRPB's text format."""
import os
import sys

import numpy as np

out, mall_pgm = sys.argv[1], sys.argv[2]
YAML = ("image: {}\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n")


def write_map(name, img):
    h, w = img.shape
    with open(os.path.join(out, name + ".pgm"), "wb") as f:
        f.write(b"P5\n%d %d\n255\n" % (w, h))
        f.write(np.ascontiguousarray(img).tobytes())
    with open(os.path.join(out, name + ".yaml"), "w") as f:
        f.write(YAML.format(name + ".pgm"))


rng = np.random.default_rng(42)
write_map("random_4000", np.where(rng.random((4000, 4000)) < 0.02, 0, 254).astype(np.uint8))
write_map("open_4000", np.where(rng.random((4000, 4000)) < 0.0001, 0, 254).astype(np.uint8))

with open(mall_pgm, "rb") as f:
    magic, dims, maxval = f.readline(), f.readline(), f.readline()
    while dims.startswith(b"#"):
        dims = maxval
        maxval = f.readline()
    w, h = map(int, dims.split())
    mall = np.frombuffer(f.read(w * h), dtype=np.uint8).reshape(h, w)
write_map("mall_760", mall)
i0, j0 = w // 2 - 100, h // 2 - 100
write_map("costmap_200", mall[j0:j0 + 200, i0:i0 + 200])

with open(os.path.join(out, "run.txt"), "w") as f:
    for k in range(2000):
        t, x, y = k * 0.05, 10 + 0.05 * k, 10 + 0.04 * k
        f.write(f"{t:.3f} {x:.4f} {y:.4f} 0.6747 0.6403 0.0 0.5 0.01\n")
