#!/usr/bin/env python3
"""Reference numbers for the paired comparison's statistics (aggregator/src/compare.rs), from
scipy and numpy on fixed data sets. The Rust unit tests hold the data and these numbers.

    python3 -m venv venv && venv/bin/pip install scipy numpy
    venv/bin/python scripts/compare-reference.py
"""
import numpy as np
import scipy
from scipy import stats

print("scipy", scipy.__version__, "numpy", np.__version__)

def rank_biserial(d):
    d = np.asarray([x for x in d if x != 0.0])
    r = stats.rankdata(np.abs(d))
    wp, wm = r[d > 0].sum(), r[d < 0].sum()
    return wp, wm, (wp - wm) / (wp + wm)

# Small, no ties, no zeros: the exact distribution.
small = [0.8, -1.3, 2.1, 0.45, 1.7, -0.2, 3.3, 0.95, 1.15, -0.6]
res = stats.wilcoxon(small, method="exact")
wp, wm, rb = rank_biserial(small)
print("small: median %.17g statistic %.17g exact p %.17g  W+ %g W- %g r %.17g"
      % (np.median(small), res.statistic, res.pvalue, wp, wm, rb))

# Ties and zeros, beyond the exact range: zeros dropped (Wilcoxon), the normal approximation
# with the tie correction, no continuity correction.
tied = [round(((k * 37) % 23 - 9) * 0.25, 2) for k in range(60)]
print("tied data:", tied)
res = stats.wilcoxon(tied, zero_method="wilcox", correction=False, method="approx")
wp, wm, rb = rank_biserial(tied)
print("tied: median %.17g statistic %.17g approx p %.17g  W+ %g W- %g r %.17g"
      % (np.median(tied), res.statistic, res.pvalue, wp, wm, rb))

# Larger without ties (n = 30, exact in scipy too).
mid = [((k * 7919) % 101 - 40) / 10.0 + 0.013 * k for k in range(30)]
print("mid data:", mid)
res = stats.wilcoxon(mid, method="exact")
wp, wm, rb = rank_biserial(mid)
print("mid: statistic %.17g exact p %.17g r %.17g" % (res.statistic, res.pvalue, rb))

# McNemar's exact test: the binomial test of the discordant pairs at 1/2.
for b, c in [(3, 11), (0, 5), (6, 6), (1, 0), (10, 25)]:
    print("mcnemar b=%d c=%d p %.17g" % (b, c, stats.binomtest(b, b + c, 0.5).pvalue))

# Holm's step-down adjustment.
p = np.array([0.01, 0.04, 0.03, 0.005, 0.5, 0.04])
order = np.argsort(p, kind="stable")
m = len(p)
adj = np.empty(m)
running = 0.0
for i, j in enumerate(order):
    running = max(running, min(1.0, (m - i) * p[j]))
    adj[j] = running
print("holm p", list(p), "adjusted", [float("%.17g" % a) for a in adj])
