"""The anchor of `fleet-agent evaluate --map` as a whole process: the same job in Python and
OpenCV. Loads the map_server map (resolution 0.05 m, origin 0), its obstacles and their exact
distance transform, then the log's records, each record's distance sampled bicubically, and
the safety metrics. Usage: evaluate_opencv.py MAP.pgm LOG"""
import sys
import cv2
import numpy as np

pgm, log, resolution, d_safe = sys.argv[1], sys.argv[2], 0.05, 0.5
img = cv2.imread(pgm, cv2.IMREAD_UNCHANGED)
occ = (255.0 - img.astype(np.float32)) / 255.0
free = np.where(occ > 0.65, 0, 255).astype(np.uint8)
d = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * resolution
d = np.flipud(d)  # map_server's row 0 is the bottom row
rec = np.loadtxt(log)
u = (rec[:, 1] / resolution - 0.5).astype(np.float32).reshape(1, -1)
v = (rec[:, 2] / resolution - 0.5).astype(np.float32).reshape(1, -1)
dist = cv2.remap(np.ascontiguousarray(d), u, v, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
dt = np.diff(rec[:, 0])
print(f"min distance {dist.min():.3f} m, time in danger {dt[(dist[0, :-1] <= d_safe)].sum() / dt.sum():.3f}")
