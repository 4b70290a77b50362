"""The anchors of the distance field: OpenCV's exact transform (DIST_L2, DIST_MASK_PRECISE,
its default threads) and scipy's distance_transform_edt, each the best of several runs on the
obstacles of a map_server map (occupied where (255 - p) / 255 > 0.65, as map_server reads it).
Prints `anchor <name> <value> <unit>` lines."""
import sys
import time

import cv2
import numpy as np
from scipy import ndimage


def best(f, reps):
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return min(times)


name, pgm, reps = sys.argv[1], sys.argv[2], int(sys.argv[3])
img = cv2.imread(pgm, cv2.IMREAD_UNCHANGED)
free = np.where((255.0 - img.astype(np.float32)) / 255.0 > 0.65, 0, 255).astype(np.uint8)
t = best(lambda: cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE), reps)
print(f"anchor opencv_{name}_ms {t * 1e3:.4f} ms (OpenCV {cv2.__version__}, "
      f"{cv2.getNumThreads()} threads)")
t = best(lambda: ndimage.distance_transform_edt(free), max(1, reps // 5))
print(f"anchor scipy_{name}_ms {t * 1e3:.4f} ms (scipy {sys.modules['scipy'].__version__})")
