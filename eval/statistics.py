"""Paired comparisons of two methods, with a bootstrap interval and a verdict no stronger than it.

Every method is scored on the same *units* (the traversal pairs of a benchmark, the queries of
an image set) with the same training *seeds*, in one or more *worlds*. A score is a table
{world: {seed: {unit: value}}}; a deterministic method (a baseline without a seed) has the seed
None, and is then the same under every seed of the other method.

The difference of two methods is the mean over worlds of each world's mean over its seeds and
units of (a - b), on the cells both scored. Its 95 % interval comes from a hierarchical paired
bootstrap: each resample draws the worlds with replacement, and in each world drawn its seeds
and its units with replacement, independently (seeds and units are crossed). Both methods see
the same draw, which is what makes it paired. Where the two do not share their seeds (two roles
trained with other seeds), each side draws its own seeds; the units are still shared.

Verdict: **holds** when the interval lies above 0 (above -margin for a claim of
non-inferiority), **does not hold** when it lies below, **not shown** otherwise, and
**not shown (N seeds)** whatever the interval where a seeded side has fewer than MIN_SEEDS seeds
in a world: two or three runs are not a spread.
"""

import dataclasses
import math

import numpy as np

RESAMPLES = 4000
MIN_SEEDS = 3
LEVEL = 0.95
SEED = 20200  # of the bootstrap: the same report from the same scores
HOLDS, NOT_HOLDS, NOT_SHOWN, NOT_MEASURED = "holds", "does not hold", "not shown", "not measured"


@dataclasses.dataclass
class Comparison:
    """a - b: the difference of the means, its interval, and the verdict."""

    difference: float | None
    low: float | None
    high: float | None
    verdict: str
    seeds: int = 0  # the fewest seeds of a seeded side in a world (0: both deterministic)
    units: int = 0  # units both scored, over the worlds
    worlds: int = 0
    dropped: int = 0  # cells only one side scored (left out of the pairing)

    def text(self, scale=100.0, digits=1, unit=" points"):
        """ "+2.2 points [-1.1, +5.4]" (scale 100: fractions as points of a percentage)."""
        if self.difference is None:
            return "not measured"
        f = f"{{:+.{digits}f}}"
        return (
            f"{f.format(scale * self.difference)}{unit} [{f.format(scale * self.low)}, "
            f"{f.format(scale * self.high)}]"
        )


def decide(low, high, seeds, margin=0.0):
    """The verdict of an interval (see the module's docstring)."""
    if low is None:
        return NOT_MEASURED
    if 0 < seeds < MIN_SEEDS:
        return f"{NOT_SHOWN} ({seeds} seed{'s' if seeds != 1 else ''})"
    if low > -margin:
        return HOLDS
    if high < -margin:
        return NOT_HOLDS
    return NOT_SHOWN


def all_of(verdicts):
    """One verdict for a claim made of several: holds when every part holds, does not hold when
    one part does not, else the weakest part's (not shown, with its seeds)."""
    if not verdicts or NOT_MEASURED in verdicts:
        return NOT_MEASURED
    if all(v == HOLDS for v in verdicts):
        return HOLDS
    if NOT_HOLDS in verdicts:
        return NOT_HOLDS
    return next(v for v in verdicts if v.startswith(NOT_SHOWN))


def interval(replicates):
    """The LEVEL percentile interval of resampled values ((None, None) if none is finite)."""
    r = np.asarray(replicates, float)
    r = r[np.isfinite(r)]
    if not len(r):
        return None, None
    q = (1 - LEVEL) / 2
    return float(np.quantile(r, q)), float(np.quantile(r, 1 - q))


class _World:
    """One world's cells of two methods as (seeds x units) arrays, NaN where a side has none."""

    def __init__(self, a, b):
        self.det_a, self.det_b = list(a) == [None], list(b) == [None]
        seeds_a, seeds_b = sorted(a, key=str), sorted(b, key=str)
        if not self.det_a and not self.det_b and seeds_a != seeds_b:
            self.paired_seeds = False
        else:
            self.paired_seeds = True
            seeds_a = seeds_b = seeds_b if self.det_a else seeds_a
        units = sorted(
            {u for s in a.values() for u in s} & {u for s in b.values() for u in s}, key=str
        )
        self.units = units

        def table(score, seeds, det):
            return np.array(
                [[score[None if det else s].get(u, np.nan) for u in units] for s in seeds], float
            ).reshape(len(seeds), len(units))

        self.a = table(a, seeds_a, self.det_a)
        self.b = table(b, seeds_b, self.det_b)
        if self.paired_seeds:  # only the cells both scored
            both = np.isfinite(self.a) & np.isfinite(self.b)
            self.dropped = int((np.isfinite(self.a) ^ np.isfinite(self.b)).sum())
            self.a[~both], self.b[~both] = np.nan, np.nan
        else:
            self.dropped = 0
        seeded = [len(seeds_a)] * (not self.det_a) + [len(seeds_b)] * (not self.det_b)
        self.seeds = min(seeded) if seeded else 0

    def means(self, rng, n):
        """(n,) resampled means of a and of b, and their point estimates."""
        cu = rng.multinomial(len(self.units), np.full(len(self.units), 1 / len(self.units)), size=n)
        ca = self._seed_counts(rng, self.a.shape[0], n)
        cb = ca if self.paired_seeds else self._seed_counts(rng, self.b.shape[0], n)
        return (
            _weighted(self.a, ca, cu),
            _weighted(self.b, cb, cu),
            float(np.nanmean(self.a)),
            float(np.nanmean(self.b)),
        )

    @staticmethod
    def _seed_counts(rng, s, n):
        return rng.multinomial(s, np.full(s, 1 / s), size=n)


def _weighted(table, seed_counts, unit_counts):
    """Mean of table's finite cells with weight seed_count x unit_count, per resample."""
    ok = np.isfinite(table)
    num = ((seed_counts @ np.where(ok, table, 0.0)) * unit_counts).sum(1)
    den = ((seed_counts @ ok.astype(float)) * unit_counts).sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return num / den


def resampled_means(a, b, resamples=RESAMPLES, seed=SEED):
    """(means of a, means of b) over the resamples and (a, b) point estimates, pooled over the
    worlds both scored; None where they share no cell. The building block of `compare` and of
    statistics that are not a plain difference (a ratio of means)."""
    worlds = [_World(a[w], b[w]) for w in sorted(set(a) & set(b), key=str)]
    worlds = [w for w in worlds if w.units and np.isfinite(w.a).any() and np.isfinite(w.b).any()]
    if not worlds:
        return None
    rng = np.random.default_rng(seed)
    per = [w.means(rng, resamples) for w in worlds]
    counts = rng.multinomial(len(worlds), np.full(len(worlds), 1 / len(worlds)), size=resamples)
    ra = (counts * np.stack([p[0] for p in per], 1)).sum(1) / len(worlds)
    rb = (counts * np.stack([p[1] for p in per], 1)).sum(1) / len(worlds)
    pa, pb = np.mean([p[2] for p in per]), np.mean([p[3] for p in per])
    return ra, rb, float(pa), float(pb), worlds


def compare(a, b, margin=0.0, resamples=RESAMPLES, seed=SEED):
    """Comparison of a - b (see the module's docstring). margin > 0: the claim that a is at least
    as good as b but for `margin` (non-inferiority)."""
    res = resampled_means(a, b, resamples, seed)
    if res is None:
        return Comparison(None, None, None, NOT_MEASURED)
    ra, rb, pa, pb, worlds = res
    low, high = interval(ra - rb)
    seeds = min(w.seeds for w in worlds)
    return Comparison(
        pa - pb,
        low,
        high,
        decide(low, high, seeds, margin),
        seeds,
        sum(len(w.units) for w in worlds),
        len(worlds),
        sum(w.dropped for w in worlds),
    )


def mean_and_interval(a, resamples=RESAMPLES, seed=SEED):
    """(mean, low, high) of one method's score alone, resampled as `compare` does."""
    res = resampled_means(a, a, resamples, seed)
    if res is None:
        return None, None, None
    low, high = interval(res[0])
    return res[2], low, high


def per_world(score):
    """{world: {world: ...}}: a score split by world, for the rows beside the pooled one."""
    return {w: {w: s} for w, s in score.items()}


def weighted_best_match_ap(dist, label, counts):
    """eval.metrics.best_match_ap with each query counted `counts` times ((n, Q) counts, one row
    a resample; dist and label: each query's best match's distance and correctness). Returns
    (n,)."""
    dist, label = np.asarray(dist, float), np.asarray(label, bool)
    keep = np.isfinite(dist)
    dist, label, counts = dist[keep], label[keep], np.asarray(counts, float)[:, keep]
    order = np.argsort(dist, kind="stable")
    dist, label, counts = dist[order], label[order], counts[:, order]
    last = np.r_[np.flatnonzero(np.diff(dist)), len(dist) - 1]
    tp = np.cumsum(counts * label, 1)[:, last]
    n = np.cumsum(counts, 1)[:, last]
    with np.errstate(invalid="ignore", divide="ignore"):
        precision = np.where(n > 0, tp / np.where(n > 0, n, 1), 1.0)
        recall = tp / tp[:, -1:]
    precision = np.c_[precision[:, ::-1], np.ones(len(counts))]
    recall = np.c_[recall[:, ::-1], np.zeros(len(counts))]
    ap = -np.trapezoid(precision, recall, axis=1)
    return np.where(tp[:, -1] > 0, ap, 0.0)  # no query right: AP 0, as set_metrics has it


def compare_ap(a, b, resamples=RESAMPLES, seed=SEED):
    """Comparison of the best-match AP of two methods on one image set, a set-level statistic
    (not a mean over queries): a and b are {seed: (dist, label)} per query ({None: ...} for a
    deterministic method); the queries are resampled, and the seeds as in `compare`."""
    if not a or not b:
        return Comparison(None, None, None, NOT_MEASURED)
    rng = np.random.default_rng(seed)
    q = len(next(iter(a.values()))[0])
    cu = rng.multinomial(q, np.full(q, 1 / q), size=resamples)
    seeds_a, seeds_b = sorted(a, key=str), sorted(b, key=str)

    def side(x, seeds, counts):
        aps = np.stack([weighted_best_match_ap(*x[s], cu) for s in seeds], 1)
        point = np.mean([weighted_best_match_ap(*x[s], np.ones((1, q)))[0] for s in seeds])
        return (counts * aps).sum(1) / counts.sum(1), point

    ca = rng.multinomial(len(seeds_a), np.full(len(seeds_a), 1 / len(seeds_a)), size=resamples)
    cb = (
        ca
        if seeds_a == seeds_b
        else rng.multinomial(len(seeds_b), np.full(len(seeds_b), 1 / len(seeds_b)), size=resamples)
    )
    (ra, pa), (rb, pb) = side(a, seeds_a, ca), side(b, seeds_b, cb)
    low, high = interval(ra - rb)
    seeded = [len(s) for s in (seeds_a, seeds_b) if s[0] is not None]
    seeds = min(seeded) if seeded else 0
    return Comparison(pa - pb, low, high, decide(low, high, seeds), seeds, q, 1)


def finite(x):
    """x when a finite number, else None (JSON has no NaN)."""
    return None if x is None or not math.isfinite(x) else float(x)
