"""eval.statistics: paired bootstrap comparisons over worlds, seeds and units, and their
verdicts."""

import numpy as np
import pytest

from eval import statistics as S
from eval.metrics import best_match_ap


def score(table, world=""):
    """{world: {seed: {unit: value}}} from {seed: [value per unit]}."""
    return {world: {s: dict(enumerate(v)) for s, v in table.items()}}


def test_a_paired_difference_holds_where_the_units_vary_far_more_than_the_difference():
    rng = np.random.default_rng(0)
    base = rng.uniform(0.2, 0.9, (3, 30))  # pairs differ widely in difficulty
    a = score({s: base[s] + 0.02 for s in range(3)})
    b = score({s: base[s] for s in range(3)})
    c = S.compare(a, b)
    assert c.difference == pytest.approx(0.02) and c.verdict == S.HOLDS
    assert 0 < c.low <= 0.02 <= c.high and (c.seeds, c.units, c.worlds) == (3, 30, 1)
    assert S.compare(b, a).verdict == S.NOT_HOLDS
    # the same numbers with the two methods' seeds told apart: no longer paired, far wider
    unpaired = S.compare(a, score({s + 10: base[s] for s in range(3)}))
    assert unpaired.high - unpaired.low > 2 * (c.high - c.low)


def test_verdicts_with_noise_few_seeds_no_cells_and_a_margin():
    rng = np.random.default_rng(1)
    noise = {s: rng.normal(0, 0.1, 20) for s in range(3)}
    zero = score({s: 0.5 + noise[s] for s in range(3)})
    other = score({s: 0.5 + rng.normal(0, 0.1, 20) for s in range(3)})
    assert S.compare(zero, other).verdict == S.NOT_SHOWN
    two = score({s: [0.9] * 5 for s in range(2)})
    assert S.compare(two, score({s: [0.1] * 5 for s in range(2)})).verdict == "not shown (2 seeds)"
    one = score({0: [0.9] * 5})
    assert S.compare(one, score({None: [0.1] * 5})).verdict == "not shown (1 seed)"
    assert (
        S.compare(zero, {}).verdict == S.NOT_MEASURED
        and S.compare(zero, {}).text() == "not measured"
    )
    # non-inferiority: 1 point behind is "at least as good" within a 2-point margin, not within 0
    a = score({s: [0.79, 0.80, 0.81] * 4 for s in range(3)})
    b = score({s: [0.80, 0.81, 0.82] * 4 for s in range(3)})
    assert S.compare(a, b).verdict == S.NOT_HOLDS
    assert S.compare(a, b, margin=0.02).verdict == S.HOLDS
    assert S.all_of([S.HOLDS, "not shown (2 seeds)"]) == "not shown (2 seeds)"
    assert S.all_of([S.HOLDS, S.NOT_HOLDS, S.NOT_SHOWN]) == S.NOT_HOLDS
    assert S.all_of([]) == S.NOT_MEASURED


def test_a_deterministic_method_pairs_with_every_seed_and_missing_cells_are_left_out():
    a = score({0: [0.9, 0.8, 0.7, 0.6], 1: [0.9, 0.8, 0.7, np.nan], 2: [0.9, 0.8, 0.7, 0.6]})
    a[""][1].pop(3)  # seed 1 did not score unit 3
    b = score({None: [0.8, 0.7, 0.6, 0.5]})
    c = S.compare(a, b)
    assert c.difference == pytest.approx(0.1) and c.dropped == 1 and c.seeds == 3
    assert c.verdict == S.HOLDS
    assert S.compare(b, b).seeds == 0 and S.compare(b, b).verdict == S.NOT_SHOWN  # [0, 0]


def test_worlds_are_resampled_so_one_world_cannot_carry_the_finding():
    rng = np.random.default_rng(2)
    base = {w: rng.uniform(0.3, 0.9, (3, 15)) for w in ("w1", "w2")}
    lift = {"w1": 0.15, "w2": -0.01}  # the method helps in one world only
    a = {w: score({s: base[w][s] + lift[w] for s in range(3)}, w)[w] for w in base}
    b = {w: score({s: base[w][s] for s in range(3)}, w)[w] for w in base}
    pooled = S.compare(a, b)
    assert pooled.difference == pytest.approx(0.07) and pooled.worlds == 2
    assert pooled.verdict == S.NOT_SHOWN  # a world drawn twice moves it below 0
    per = [S.compare(S.per_world(a)[w], S.per_world(b)[w]).verdict for w in ("w1", "w2")]
    assert per == [S.HOLDS, S.NOT_HOLDS]
    assert S.compare(a, b) == pooled  # seeded: the same interval again


def test_the_weighted_best_match_ap_is_vprbenchs_ap_on_the_resampled_queries():
    rng = np.random.default_rng(3)
    d = rng.uniform(0, 1, (40, 25))
    pos = rng.uniform(0, 1, (40, 25)) < 0.1
    d[pos] -= 0.3
    best = d.argmin(1)
    dist, label = d[np.arange(40), best], pos[np.arange(40), best]
    assert S.weighted_best_match_ap(dist, label, np.ones((1, 40)))[0] == pytest.approx(
        best_match_ap(d, pos)
    )
    counts = rng.multinomial(40, np.full(40, 1 / 40), size=3)
    for row in counts:
        idx = np.repeat(np.arange(40), row)
        assert S.weighted_best_match_ap(dist, label, row[None])[0] == pytest.approx(
            best_match_ap(d[idx], pos[idx])
        )
    worse = {None: (dist, label & (np.arange(40) % 3 > 0))}  # a third of its right matches lost
    c = S.compare_ap({0: (dist, label), 1: (dist, label), 2: (dist, label)}, worse)
    assert c.difference > 0 and c.verdict == S.HOLDS and c.units == 40
