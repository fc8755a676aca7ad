"""Golden tests: small cases whose expected numbers are worked out by hand from the convention definitions
(protocols.md), with the arithmetic in the comments. 1-D descriptors make every L2 distance a difference
|a - b| (float32 inputs: e.g. 0.5 - 0.45f = 0.0500000119); 2-D unit vectors make cosine distances 1 - cos(dθ).
The threshold grids: imlpr t_j = j/999 (accepted when d < t_j, i.e. j > 999 d); logg3d t_j = 0.001 (j + 1)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lprbench.metrics import Side, evaluate_pair

E = 1e-8  # the released code's stabilising term


def side(name, rows, fillers=()):
    """rows: (t, x, y, z, descriptor...) tuples."""
    rows = list(rows) + list(fillers)
    a = np.asarray(rows, dtype=np.float64)
    return Side(name, a[:, 4:].astype(np.float32), a[:, 0], a[:, 1:4])


def f1_imlpr(tp, fp, fn):
    p = tp / (tp + fp + E)
    r = tp / (tp + fn + E)
    return p, r, 2 * p * r / (p + r + E)


# --------------------------------------------------------------------------------------- imlpr, intra
# Thirteen real scans (t s, x, y, z, descriptor) and 220 fillers recorded LATER (t >= 1000 s), far away
# (x >= 10 km) and with descriptors 5.001 ... 5.220, next to r9's 5.0. N_db = 233, so k_0.1% =
# max(round(0.233), 1) = 1, k_1% = round(2.33) = 2, K = max(200, 30, 1) = 200. Earliest t = 20 s.
IMLPR_INTRA = [
    (20, 0, 0, 0, 0.00),     # r0  initial window (0 s < 90)
    (40, 100, 0, 0, 0.50),   # r1  initial window
    (60, 200, 0, 0, 1.00),   # r2  initial window
    (100, 5, 0, 0, 0.10),    # r3  initial window (80 s < 90)
    (110, 103, 0, 0, 0.45),  # r4  90 s: evaluated. db t<50 {r0,r1}; true r1 (3 m); top-1 r1 d=.05 correct
    (120, 208, 0, 0, 0.30),  # r5  db t<60 {r0,r1}: r2 (8 m) has t=60, not < 60 -> no_true_neighbour
    (130, 10, 0, 0, 0.40),   # r6  db t<70 {r0,r1,r2}; true r0 at exactly 10 m (<= counts); ranked r1 .10,
                             #     r0 .40 -> top-1 r1 wrong d=.10, first hit rank 1
    (200, 100, 0, 0, 0.95),  # r7  db {r0..r6}; true r1, r4; ranked r2 .05, r1 .45 -> wrong d=.05, rank 1
    (210, 300, 0, 0, 0.70),  # r8  nothing within 10 m -> no_true_neighbour
    (220, 0, 5, 0, 5.00),    # r9  true r0 (5 m), r3 (7.1 m); whole-session top-200 = itself + 199 fillers,
                             #     all with t >= 160 -> filtered_out
    (230, 200, 3, 0, 2.20),  # r10 db {r0..r6}; true r2 (3 m), r5 (8.5 m); top-1 r2 correct at d=1.2 (> grid)
    (240, 103, 2, 0, 0.47),  # r11 true r1 (3.6 m), r4 (2 m); ranked r4 .02, r1 .03 -> correct d=.02
    (250, 0, 0, 0, 0.62),    # r12 true r0, r3, r6 (10 m); ranked r1 .12, r4 .17, r6 .22 -> wrong d=.12, rank 2
]
IMLPR_FILLERS = [(1000 + i, 10000 + 30 * i, 0, 0, 5.0 + 0.001 * (i + 1)) for i in range(220)]


def test_imlpr_intra_golden():
    s = side("S", IMLPR_INTRA, IMLPR_FILLERS)
    res = evaluate_pair(s, s, intra=True, convention="imlpr", radius=10.0,
                        time_params={"start_skip_s": 90, "exclude_s": 60})
    m, rec = res.metrics, res.records
    # fillers (t >= 1000) are evaluated-in-time queries without any neighbour within 10 m: 220 + r5 + r8
    assert m["queries_skipped"] == {"initial_window": 4, "no_true_neighbour": 222, "filtered_out": 1}
    assert m["queries_evaluated"] == 6 and m["queries_total"] == 233
    assert list(rec.skip[:13]) == ["initial_window"] * 4 + ["", "no_true_neighbour", "", "", "no_true_neighbour",
                                                            "filtered_out", "", "", ""]
    ev = [4, 6, 7, 10, 11, 12]
    assert list(rec.top1_id[ev]) == [1, 1, 2, 2, 4, 1]
    assert list(rec.first_hit_rank[ev]) == [0, 1, 1, 0, 0, 2]
    assert list(rec.n_true[ev]) == [1, 1, 2, 2, 2, 3]
    # R@1: r4, r10, r11 of 6; R@5..25: every rank < 5; R@0.1% (k=1) = R@1; R@1% (k=2): ranks 0,1,1,0,0 -> 5/6
    assert m["recall@1"] == pytest.approx(3 / 6)
    assert m["recall@5"] == m["recall@10"] == m["recall@25"] == pytest.approx(1.0)
    assert (m["k@0.1%"], m["k@1%"]) == (1, 2)
    assert m["recall@0.1%"] == pytest.approx(3 / 6)
    assert m["recall@1%"] == pytest.approx(5 / 6)
    # F1: correct d = .0200000107 (r11), .0500000119 (r4), 1.2 (r10); wrong .0500000119 (r7), .099999994 (r6),
    # .1200000048 (r12). Accepted when j > 999 d: r11 from j=20, r4 and r7 from 50, r6 from 100, r12 from 120,
    # r10 never.            j:  0..19    20..49   50..99   100..119  120..999
    intervals = [(0, 20, 0, 0, 3), (20, 50, 1, 0, 2), (50, 100, 2, 1, 1), (100, 120, 2, 2, 1),
                 (120, 1000, 2, 3, 1)]  # (from, to, TP, FP, FN)
    p = np.zeros(1000)
    r = np.zeros(1000)
    f = np.zeros(1000)
    for a, b, tp, fp, fn in intervals:
        p[a:b], r[a:b], f[a:b] = f1_imlpr(tp, fp, fn)
    # the best is TP=2 FP=1 FN=1: P = R = 2/(3+1e-8) -> F1 = 2PR/(P+R+1e-8) ~ 2/3, first at j = 50
    assert m["max_f1"] == pytest.approx(f1_imlpr(2, 1, 1)[2], rel=1e-12)
    assert m["max_f1"] == pytest.approx(2 / 3, abs=1e-7)
    assert m["max_f1_threshold"] == pytest.approx(50 / 999)
    order = np.argsort(r)  # the released AUC: trapezoid of P over recall sorted by numpy's argsort
    assert m["auc"] == pytest.approx(float(np.trapezoid(p[order], r[order])), rel=1e-12)
    assert m["grid_coverage"] == pytest.approx(5 / 6)  # r10's top-1 distance 1.2 lies beyond the grid's end
    assert m["ap"] is None and m["recall@100%precision"] is None
    curve = res.rescore()
    assert curve == m


# --------------------------------------------------------------------------------------- imlpr, inter
# Database: 7 real scans and 243 far fillers (x >= 5 km, descriptors >= 10): N_db = 250, so
# k_1% = round(2.5) = 2 (half to even; half-up would give 3) and k_0.1% = max(round(0.25), 1) = 1.
INTER_DB = [(0, 0, 0, 0, 0.0), (1, 50, 0, 0, 0.3), (2, 100, 0, 0, 0.6), (3, 150, 0, 30, 0.9),
            (4, 200, 0, 0, 1.2), (5, 300, 0, 0, 1.4), (6, 350, 0, 0, 1.6)]
INTER_FILLERS = [(7 + i, 5000 + 20 * i, 0, 0, 10 + 0.01 * i) for i in range(243)]
INTER_Q = [
    (0, 2, 0, 0, 0.05),     # b0 true a0 (2 m); top-1 a0 d=.05 correct
    (1, 50, 8, 0, 0.50),    # b1 true a1 (8 m); ranked a2 .10, a1 .20 -> wrong d=.10, rank 1
    (2, 150, 5, 0, 0.88),   # b2 true a3: 5 m in x-y (30.4 m in 3-D; positives are 2-D); top-1 a3 d=.02
    (3, 400, 0, 0, 0.50),   # b3 nothing within 10 m -> skipped
    (4, 200, 10, 0, 1.23),  # b4 true a4 at exactly 10 m; top-1 a4 d=.03 correct
    (5, 100, 0, 0, 0.95),   # b5 true a2 (0 m); ranked a3 .05, a4 .25, a2 .35 -> wrong d=.05, rank 2
    (6, 0, 5, 0, 1.27),     # b6 true a0; ranked a4 .07 a5 .13 a6 .33 a3 .37 a2 .67 a1 .97 a0 -> rank 6
]


def test_imlpr_inter_golden():
    db = side("A", INTER_DB, INTER_FILLERS)
    res = evaluate_pair(db, side("B", INTER_Q), intra=False, convention="imlpr", radius=10.0)
    m, rec = res.metrics, res.records
    assert m["queries_evaluated"] == 6 and m["queries_skipped"]["no_true_neighbour"] == 1
    assert rec.skip[3] == "no_true_neighbour"
    assert list(rec.first_hit_rank[[0, 1, 2, 4, 5, 6]]) == [0, 1, 0, 0, 2, 6]
    assert m["recall@1"] == pytest.approx(3 / 6)
    assert m["recall@5"] == pytest.approx(5 / 6)  # b6's rank 6 misses
    assert m["recall@10"] == pytest.approx(1.0)
    assert (m["k@1%"], m["k@0.1%"]) == (2, 1)
    assert m["recall@1%"] == pytest.approx(4 / 6)  # ranks < 2: b0, b1, b2, b4
    assert m["recall@0.1%"] == pytest.approx(3 / 6)
    # accepted from j: b2 20 (d .0199999809), b4 30 (.0299999714), b0 50 (.0500000007) correct;
    # b5 50 (.0500000119), b6 70 (.0699999332), b1 100 (.1000000238) wrong.
    #   j 30..49: TP2 FP0 FN1 -> F1 .8;  j 50..69: TP3 FP1 FN0 -> P .75 R 1 F1 .857;  j 70..: lower
    assert m["max_f1"] == pytest.approx(f1_imlpr(3, 1, 0)[2], rel=1e-12)
    assert m["max_f1_threshold"] == pytest.approx(50 / 999)
    assert m["grid_coverage"] == 1.0


def test_python_round_half_to_even_in_k():
    from lprbench.metrics import fraction_k

    # 0.1 %: 500 -> round(0.5) = 0 -> 1; 1500 -> 2; 2500 -> round(2.5) = 2; 3500 -> 4; 4500 -> 4
    assert [fraction_k(n, 1 / 1000) for n in (1, 499, 500, 1500, 2500, 3500, 4500, 15000)] == [1, 1, 1, 2, 2, 4, 4, 15]
    # 1 %: 50 -> 0 -> 1; 150 -> 2; 250 -> 2; 350 -> 4; 15000 -> 150
    assert [fraction_k(n, 1 / 100) for n in (50, 150, 250, 350, 251, 15000)] == [1, 2, 2, 4, 3, 150]


# --------------------------------------------------------------------------------------- logg3d, intra
def unit(deg):
    return (math.cos(math.radians(deg)), math.sin(math.radians(deg)))


def cosd(deg):
    return 1 - math.cos(math.radians(deg))


# (t, x, y, z, heading of the 2-D unit descriptor). skip = 90 s; database of a query = rows up to and
# including the first one with t > t_q - 90 (the released slice [:tt+1]).
LOGG3D = [
    (0, 0, 0, 0, 0),         # s0 initial window
    (10, 50, 0, 0, 90),      # s1 initial window
    (20, 100, 0, 0, 180),    # s2 initial window
    (100, 1, 0, 2, 170),     # s3 db [:3] (first t > 10 is s2, kept): top-1 s2 (10 deg), 99 m away -> FP;
                             #    revisit: s0 at sqrt(1+4) = 2.24 m < 3 -> FN when rejected
    (105, 50, 2, 0, 80),     # s4 db [:3]: top-1 s1 (10 deg), 2 m -> TP; revisit (s1 2 m)
    (110, 0, 10, 0, 0),      # s5 db [:4]: top-1 s0 (0 deg, d=0) 10 m -> ignored (3 < 10 <= 20); not a revisit
    (200, 100, 0, 2.5, 300),  # s6 first t > 110 is s6 itself: db [:7] holds the query -> top-1 itself, d=0,
                              #    0 m -> TP; revisit (s2 2.5 m)
    (210, 300, 0, 0, 120),   # s7 db [:7]: top-1 s1 (30 deg), 250 m -> FP; not a revisit
    (220, 50, 0, 2.9, 95),   # s8 db [:7]: top-1 s1 (5 deg), 2.9 m -> TP; revisit (2.9 < 3)
    (230, 100, 3, 0, 180),   # s9 db [:7]: top-1 s2 (0 deg), exactly 3 m -> TP (<= 3) yet NOT a revisit (< 3)
]


def logg3d_side(name, rows):
    a = np.asarray(rows, dtype=np.float64)
    desc = np.asarray([unit(h) for h in a[:, 4]], dtype=np.float32)
    return Side(name, desc, a[:, 0], a[:, 1:4])


def test_logg3d_intra_golden():
    s = logg3d_side("L", LOGG3D)
    res = evaluate_pair(s, s, intra=True, convention="logg3d", radius=10.0,
                        time_params={"start_skip_s": 90, "exclude_s": 60})
    m, rec = res.metrics, res.records
    assert res.params["radius"] == 3.0 and res.params["radius_source"] == "convention"
    assert res.params["ignored"] == {"radius": 10.0, "start_skip_s": 90.0, "exclude_s": 60.0}
    assert res.params["distance"] == "cosine" and res.params["dims"] == 3
    assert m["queries_skipped"] == {"initial_window": 3} and m["queries_evaluated"] == 7
    assert list(rec.top1_id[3:]) == [2, 1, 0, 6, 1, 1, 2]
    assert list(rec.revisit[3:]) == [True, True, False, True, False, True, False]
    assert m["revisits"] == 4
    np.testing.assert_allclose(rec.top1_distance[3:], [cosd(10), cosd(10), 0, 0, cosd(30), cosd(5), 0],
                               atol=1e-6)
    # recall@1 = revisits whose top-1 is within 3 m: s4, s6, s8 of s3, s4, s6, s8
    assert m["recall@1"] == pytest.approx(3 / 4)
    # accepted when d < 0.001 (j + 1): d=0 (s5, s6, s9) always; s8 (cos 5 deg: .0038) from j=3; s3, s4
    # (.0152) from j=15; s7 (.134) from j=133.
    #   j 0..2:   TP 2 (s6, s9)  FP 0   FN 3 (s3 s4 s8)  -> P 1, R .4, F1 .571
    #   j 3..14:  TP 3           FP 0   FN 2             -> F1 .75
    #   j 15..132: TP 4          FP 1 (s3)  FN 0         -> P .8, R 1, F1 = 1.6/1.8 = 8/9
    #   j 133..:  TP 4           FP 2 (s3, s7)            -> F1 .8
    assert m["max_f1"] == pytest.approx(8 / 9)
    assert m["max_f1_threshold"] == pytest.approx(np.linspace(0.001, 1, 1000)[15])
    assert m["grid_coverage"] == 1.0
    assert m["recall@5"] is None and m["recall@1%"] is None and m["ap"] is None


def test_logg3d_inter_golden():
    db = logg3d_side("D", [(0, 0, 0, 0, 0), (1, 10, 0, 0, 90), (2, 40, 0, 0, 180)])
    q = logg3d_side("Q", [
        (0, 1, 0, 0, 10),    # top-1 e0 (10 deg) 1 m -> TP; revisit
        (1, 25, 0, 0, 100),  # top-1 e1 (10 deg) 15 m -> ignored; not a revisit (15 m from e1 and e2)
        (2, 40, 0, 1, 95),   # top-1 e1 (5 deg) 30 m -> FP; revisit (e2 1 m)
    ])
    m = evaluate_pair(db, q, intra=False, convention="logg3d").metrics
    # j 0..2: nothing accepted with TP -> 0; j 3..14: FP only -> 0 (TP = 0); j >= 15: TP 1 FP 1 FN 0 -> 2/3
    assert m["max_f1"] == pytest.approx(2 / 3)
    assert m["max_f1_threshold"] == pytest.approx(np.linspace(0.001, 1, 1000)[15])
    assert m["recall@1"] == pytest.approx(1 / 2)
    assert m["queries_evaluated"] == 3


# --------------------------------------------------------------------------------------- pnv
# Database N_db = 3000: t0 at the origin (descriptor .275), 30 decoys 20 m apart from x = 1 km with
# descriptors .01 ... .30, 2969 far fillers. k_1% = round(30) = 30 > 25 retrieved.
PNV_DB = ([(0, 0, 0, 0, 0.275)] + [(1 + i, 1000 + 20 * i, 0, 0, 0.01 * (i + 1)) for i in range(30)]
          + [(31 + i, 100000 + 30 * i, 0, 0, 100 + 0.001 * i) for i in range(2969)])
PNV_Q = [
    (0, 1, 0, 0, 0.0),       # q0 true t0; 27 decoys (.01 ... .27) are nearer than .275 -> rank 27 > 25 retrieved
    (1, 1000, 0, 0, 0.01),   # q1 true d0 (0 m; d1 is 20 m away); top-1 d0 -> hit
    (2, 1100, 5, 0, 0.036),  # q2 true d5 (5 m); ranked d3 .004 d2 .006 d4 .014 d1 .016 d5 .024 -> rank 4
    (3, 9999, 9999, 0, 0.5),  # q3 no true neighbour -> skipped
]


def test_pnv_golden():
    db, q = side("D", PNV_DB), side("Q", PNV_Q)
    res = evaluate_pair(db, q, intra=False, convention="pnv", radius=10.0)
    m = res.metrics
    assert m["queries_evaluated"] == 3 and m["queries_skipped"] == {"no_true_neighbour": 1}
    assert list(res.records.first_hit_rank[:3]) == [-1, 0, 4]
    assert m["recall@1"] == pytest.approx(1 / 3)
    assert m["recall@5"] == m["recall@10"] == m["recall@25"] == pytest.approx(2 / 3)
    # k_1% = 30, but the code retrieves 25: q0's rank 27 is never seen -> 2/3 (uncapped it would be 3/3)
    assert m["k@1%"] == 30 and m["recall@1%"] == pytest.approx(2 / 3)
    assert "within the 25 retrieved" in m["note"]
    assert m["max_f1"] is None and m["recall@0.1%"] is None and m["grid_coverage"] is None
    # without a protocol radius pnv uses its own 25 m: d4 and d6 (20.6 m from q2) become true -> rank 2
    res25 = evaluate_pair(db, q, intra=False, convention="pnv")
    assert res25.params["radius"] == 25.0 and res25.params["radius_source"] == "convention"
    assert res25.records.first_hit_rank[2] == 2


# --------------------------------------------------------------------------------------- standard, intra
# 20 fillers in the first 20 s (initial window; far away; descriptors >= 100) + 11 real scans: N = 31,
# k_1% = max(round(.31), 1) = 1, K = 25. The database of a query: t_db < t_q - 60, an exact masked search.
STANDARD = [
    (20, 0, 0, 0, 0.00),     # r0 initial window
    (40, 100, 0, 0, 0.50),   # r1 initial window
    (60, 200, 0, 0, 1.00),   # r2 initial window
    (95, 300, 0, 0, 0.20),   # r3 db {fillers, r0}: no true -> non-revisit; top-1 r0 d=.20 wrong
    (110, 103, 0, 0, 0.45),  # r4 db {.., r0, r1}: revisit; top-1 r1 d=.0500000119 correct
    (120, 208, 0, 0, 0.32),  # r5 db {.., r0, r1} (r2 at t=60 excluded): non-revisit; top-1 r1 d=.18 wrong
    (130, 10, 0, 0, 0.40),   # r6 db {.., r0, r1, r2}: revisit (r0 10 m); top-1 r1 d=.10 wrong, rank 1
    (200, 100, 0, 0, 0.95),  # r7 db {r0..r6}: revisit (r1, r4); top-1 r2 d=.0500000119 wrong, rank 1
    (210, 300, 5, 0, 0.72),  # r8 revisit (r3 5 m); ranked r1 .22 r4 .27 r2 .28 r6 .32 r5 .40 r3 -> rank 5
    (220, 0, 5, 0, 0.03),    # r9 revisit (r0 5 m); top-1 r0 d=.03 correct
    (230, 500, 0, 0, 1.50),  # r10 non-revisit; top-1 r2 d=.50 wrong
]
STANDARD_FILLERS = [(i, 10000 + 30 * i, 0, 0, 100 + i) for i in range(20)]


def test_standard_intra_golden():
    s = side("S", STANDARD, STANDARD_FILLERS)
    res = evaluate_pair(s, s, intra=True, convention="standard", radius=10.0,
                        time_params={"start_skip_s": 90, "exclude_s": 60})
    m, rec = res.metrics, res.records
    assert m["queries_evaluated"] == 8 and m["queries_skipped"] == {"initial_window": 23}
    assert m["revisits"] == 5
    assert list(rec.top1_id[3:11]) == [0, 1, 1, 1, 2, 1, 0, 2]
    # recalls over the 5 revisits r4 r6 r7 r8 r9 (ranks 0, 1, 1, 5, 0)
    assert m["recall@1"] == pytest.approx(2 / 5)
    assert m["recall@5"] == pytest.approx(4 / 5)
    assert m["recall@10"] == pytest.approx(1.0)
    assert m["recall@1%"] == pytest.approx(2 / 5)  # k = 1
    # exact PR, thresholds at the distinct top-1 distances (d <= t):
    #   .03 r9 TP                   TP1 FP0 FN4 -> P 1   R 1/5
    #   .05 r4 TP + r7 FP (a tie)   TP2 FP1 FN2 -> P 2/3 R 2/4   F1 = 4/7
    #   .10 r6 FP (revisit)         TP2 FP2 FN1 -> P 1/2 R 2/3   F1 = 4/7 (not above: the first is kept)
    #   .18 r5 FP                   TP2 FP3 FN1 -> P 2/5 R 2/3
    #   .20 r3 FP                   TP2 FP4 FN1 -> P 1/3 R 2/3
    #   .22 r8 FP (revisit)         TP2 FP5 FN0 -> P 2/7 R 1
    #   .50 r10 FP                  TP2 FP6 FN0 -> P 1/4 R 1
    p = [1, 2 / 3, 1 / 2, 2 / 5, 1 / 3, 2 / 7, 1 / 4]
    r = [1 / 5, 1 / 2, 2 / 3, 2 / 3, 2 / 3, 1, 1]
    f1 = [2 * a * b / (a + b) for a, b in zip(p, r)]
    assert m["max_f1"] == pytest.approx(4 / 7)
    assert m["max_f1_threshold"] == pytest.approx(0.05, abs=1e-6)
    assert max(f1) == pytest.approx(4 / 7)
    # AP = .2*1 + .3*(2/3) + (1/6)*(1/2) + (1/3)*(2/7) = 1/5 + 1/5 + 1/12 + 2/21 = 243/420
    assert m["ap"] == pytest.approx(243 / 420)
    assert m["recall@100%precision"] == pytest.approx(1 / 5)
    assert m["grid_coverage"] is None and m["recall@0.1%"] is None and m["auc"] is None


def test_standard_inter_golden():
    # the imlpr inter case under `standard`: b3 (no neighbour) now counts, as a non-revisit whose top-1 a2
    # (d = .1000000238, tied with b1's) is a false positive once accepted.
    db = side("A", INTER_DB, INTER_FILLERS)
    m = evaluate_pair(db, side("B", INTER_Q), intra=False, convention="standard", radius=10.0).metrics
    assert m["queries_evaluated"] == 7 and m["revisits"] == 6
    assert m["recall@1"] == pytest.approx(3 / 6) and m["recall@5"] == pytest.approx(5 / 6)
    assert m["recall@1%"] == pytest.approx(4 / 6)  # k = round(2.5) = 2
    # sorted: b2 T .02, b4 T .03, b0 T .05, b5 F .05+, b6 F .07, {b1 F, b3 F} .10
    #   R: 1/6 2/6 3/6 3/5 3/4 1     P: 1 1 1 3/4 3/5 3/7
    assert m["ap"] == pytest.approx(3 / 6 + (3 / 5 - 1 / 2) * 0.75 + (3 / 4 - 3 / 5) * 0.6 + (1 / 4) * 3 / 7)
    assert m["recall@100%precision"] == pytest.approx(1 / 2)
    assert m["max_f1"] == pytest.approx(2 / 3)
