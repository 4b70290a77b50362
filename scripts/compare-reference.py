#!/usr/bin/env python3
"""Reference numbers for the paired comparison's statistics (core/src/stats/compare.rs), from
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


def holm(p):
    """Holm's step-down adjustment."""
    p = np.asarray(p, dtype=float)
    order = np.argsort(p, kind="stable")
    m = len(p)
    adj = np.empty(m)
    running = 0.0
    for i, j in enumerate(order):
        running = max(running, min(1.0, (m - i) * p[j]))
        adj[j] = running
    return adj


p = np.array([0.01, 0.04, 0.03, 0.005, 0.5, 0.04])
print("holm p", list(p), "adjusted", [float("%.17g" % a) for a in holm(p)])

# Benjamini-Hochberg's step-up adjustment of the same p-values.
print("bh p", list(p), "adjusted",
      [float("%.17g" % a) for a in stats.false_discovery_control(p, method="bh")])


# A fleet: a baseline and three planners on 24 tasks (seed 1), values on grids of 1/4 s and
# 1/32 m (exact in binary, so ties and zero differences are exact), some runs failed. The
# Rust test builds the same runs (`fleet()` in compare.rs).
PLANNERS = ["base", "p1", "p2", "p3"]
TT_OFFSET = [0, -4, -1, 0]  # quarters of a second
D_OFFSET = [0, 1, 0, -1]  # 32nds of a metre
TASKS = 24
# Run k of planner j fails (collides) when k % FAIL_EVERY[j] == FAIL_AT[j].
FAIL_EVERY = [4, 12, 6, 4]
FAIL_AT = [0, 5, 1, 1]


def run(j, k):
    tt = 20.0 + (k % 5) * 0.5 + (TT_OFFSET[j] + ((k * 37 + j * 11) % 9 - 4) * (j > 0)) * 0.25
    d = 0.5 + (k % 4) * 0.0625 + (D_OFFSET[j] + ((k * 17 + j * 5) % 7 - 3) * (j > 0)) / 32.0
    reached = k % FAIL_EVERY[j] != FAIL_AT[j]
    return tt, d, reached


def wilcoxon_p(d):
    nz = [x for x in d if x != 0.0]
    if not nz:
        return None, 0
    a = np.abs(nz)
    exact = len(nz) <= 50 and len(set(a)) == len(a)
    if exact:
        res = stats.wilcoxon(nz, method="exact")
    else:
        res = stats.wilcoxon(nz, zero_method="wilcox", correction=False, method="approx")
    return float(res.pvalue), len(nz)


tests = []  # (family, row, p)
for j in (1, 2, 3):
    runs = [(run(j, k), run(0, k)) for k in range(TASKS)]
    # travel_time: read on reached runs only (both runs of the pair reached).
    d = [p[0] - b[0] for p, b in runs if p[2] and b[2]]
    pv, n = wilcoxon_p(d)
    print("fleet p%d travel_time pairs %d nonzero %d p %.17g median %.17g base median %.17g"
          % (j, len(d), n, pv, np.median(d),
             np.median([b[0] for p, b in runs if p[2] and b[2]])))
    tests.append(("travel_time", "p%d travel_time" % j, pv))
    # runs=all: every pair.
    d_all = [p[0] - b[0] for p, b in runs]
    pv_all, n_all = wilcoxon_p(d_all)
    print("fleet runs=all p%d travel_time pairs %d p %.17g" % (j, len(d_all), pv_all))
    # min_obstacle_distance: every run.
    d = [p[1] - b[1] for p, b in runs]
    pv, n = wilcoxon_p(d)
    print("fleet p%d min_obstacle_distance pairs %d nonzero %d p %.17g" % (j, len(d), n, pv))
    tests.append(("min_obstacle_distance", "p%d min_obstacle_distance" % j, pv))
    b_only = sum(1 for p, b in runs if b[2] and not p[2])
    p_only = sum(1 for p, b in runs if p[2] and not b[2])
    pv = stats.binomtest(b_only, b_only + p_only, 0.5).pvalue
    print("fleet p%d success baseline_only %d planner_only %d p %.17g" % (j, b_only, p_only, pv))
    tests.append(("success", "p%d success" % j, float(pv)))

allp = [t[2] for t in tests]
print("fleet family=all holm", ["%s %.17g" % (t[1], a) for t, a in zip(tests, holm(allp))])
for fam in ("travel_time", "min_obstacle_distance", "success"):
    rows = [t for t in tests if t[0] == fam]
    ps = [t[2] for t in rows]
    print("fleet family=metric %s holm" % fam,
          ["%s %.17g" % (t[1], a) for t, a in zip(rows, holm(ps))])
    print("fleet family=bh %s bh" % fam,
          ["%s %.17g" % (t[1], a)
           for t, a in zip(rows, stats.false_discovery_control(ps, method="bh"))])
