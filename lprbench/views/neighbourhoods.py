"""The exact k nearest neighbours of every point of a cloud, reduced on the fly to what the normal ratio needs:
the centred 3 x 3 moment matrix of each neighbourhood, the distance of its farthest member and its members.

Why hand-written (compiled by numba) rather than a library k-d tree: a k-d tree library answers one query at a
time — it walks the tree from the root for every point and keeps its answers in a sorted list — and the fastest
ones measured (FLANN's exact tree, pykdtree, scipy's cKDTree; README, performance table) spend 200-330 ms of
CPU on the 120k points of a real OS2-128 scan. Here every point is a query and the queries are the cloud's own
points, so the work is shared by the points of one leaf:
  1. a k-d tree with leaves of at most LEAF_SIZE points (cut at the middle of the widest side of each node's
     tight bounding box, as FLANN and cKDTree do), its points stored in leaf order;
  2. per leaf, a first answer for each of its points from the smallest subtree around the leaf that holds at
     least k + 1 points ("home"); the largest of those (k + 1)-th distances bounds the search of the whole
     leaf: the leaves whose boxes lie within it of the leaf's box are found in one walk of the tree, nearest
     first;
  3. per point, those leaves' points in turn, skipping a leaf whose box is farther from the point than the
     point's current (k + 1)-th distance. The k + 1 best are kept unsorted with their maximum tracked: no order
     is needed, only the set (one of them at distance 0, the point itself or an exact twin, is dropped as the
     released code drops the first of its sorted answer).
Exact: a point within the true (k + 1)-th distance of a query lies in a leaf whose box is at most that far from
the query, hence from the query's leaf box, and the bound of step 2 is never below it; distances are compared
in float64 from the coordinate differences. Ties at the (k + 1)-th distance keep the first point met (a library
breaks them its own way: the values may differ there, as between any two k-NN implementations).

The kernels release the GIL (`nogil`): the leaves are split among threads, which write disjoint rows.
Compiled on first use and cached beside this file (numba's `cache=True`); a process that finds the cache loads
it in well under a second.
"""

from __future__ import annotations

import numpy as np
from numba import njit

LEAF_SIZE = 32  # points per leaf at most: the fastest of 16-48 on the real scan (24-32 within 3 %)


def neighbourhoods(points: np.ndarray, k: int, *, threads: int = 1
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each of the N points (N, 3) float64 (N > k), its k nearest others: their centred moment matrix
    sum (d - mean)(d - mean)^T over the offsets d from the point, as the six entries (N, 6) in the order
    xx, yy, zz, xy, xz, yz; the distance of the farthest of them (N,); their indices (N, k) int32 (any order)."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    n = len(points)
    if n <= k:
        raise ValueError(f"{n} points have no {k} nearest others")
    tree = _tree(points, LEAF_SIZE)
    leaves = np.flatnonzero(tree[3] == -1)  # nodes without children
    moments, farthest = np.empty((n, 6)), np.empty(n)
    members = np.empty((n, k), np.int32)
    blocks = np.array_split(leaves, max(1, min(threads, len(leaves))))

    def block(which: np.ndarray) -> None:
        _neighbourhoods_of_leaves(*tree, which, k, moments, farthest, members)

    if len(blocks) == 1:
        block(blocks[0])
    else:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(len(blocks)) as pool:
            list(pool.map(block, blocks))
    return moments, farthest, members


@njit(cache=True, nogil=True)
def _tree(points, leaf_size):
    """The k-d tree: coordinates in leaf order (X, Y, Z), the original index of each (order), and per node its
    box (lo, hi), children (left, right; -1 for a leaf), parent, and the range [start, end) of its points."""
    n = points.shape[0]
    order = np.arange(n)
    X, Y, Z = points[:, 0].copy(), points[:, 1].copy(), points[:, 2].copy()  # swapped along with order
    cap = 2 * n  # a binary tree with at most n leaves
    lo, hi = np.empty((cap, 3)), np.empty((cap, 3))
    left, right, parent = np.empty(cap, np.int64), np.empty(cap, np.int64), np.empty(cap, np.int64)
    start, end = np.empty(cap, np.int64), np.empty(cap, np.int64)
    stack = np.empty(cap, np.int64)
    start[0], end[0], parent[0] = 0, n, -1
    stack[0], top, count = 0, 1, 1
    while top > 0:
        top -= 1
        node = stack[top]
        s, e = start[node], end[node]
        left[node] = right[node] = -1
        for d, C in enumerate((X, Y, Z)):
            low, high = np.inf, -np.inf
            for i in range(s, e):
                low, high = min(low, C[i]), max(high, C[i])
            lo[node, d], hi[node, d] = low, high
        if e - s <= leaf_size:
            continue
        dim = 0
        for d in range(1, 3):
            if hi[node, d] - lo[node, d] > hi[node, dim] - lo[node, dim]:
                dim = d
        C = X if dim == 0 else Y if dim == 1 else Z
        cut = 0.5 * (lo[node, dim] + hi[node, dim])
        i, j = s, e - 1
        while i <= j:  # points below the cut first
            if C[i] < cut:
                i += 1
            else:
                order[i], order[j] = order[j], order[i]
                X[i], X[j] = X[j], X[i]
                Y[i], Y[j] = Y[j], Y[i]
                Z[i], Z[j] = Z[j], Z[i]
                j -= 1
        if i == s or i == e:  # all coordinates equal (duplicates), or the cut rounds onto the lowest: a leaf
            continue
        a, b = count, count + 1
        start[a], end[a], start[b], end[b] = s, i, i, e
        parent[a] = parent[b] = node
        left[node], right[node] = a, b
        stack[top], stack[top + 1] = a, b
        top, count = top + 2, count + 2
    return (X, Y, Z, left[:count].copy(), right[:count].copy(), parent[:count].copy(), start[:count].copy(),
            end[:count].copy(), lo[:count].copy(), hi[:count].copy(), order)


@njit(cache=True, nogil=True, inline="always")
def _farthest_slot(d2, base, m):
    slot, largest = base, d2[base]  # the maximum kept in a register, not read back through d2
    for c in range(base + 1, base + m):
        if d2[c] > largest:
            slot, largest = c, d2[c]
    return slot


@njit(cache=True, nogil=True, inline="always")
def _scan(X, Y, Z, j0, j1, qx, qy, qz, d2, found, base, m, slot, buffer):
    """Offer the points j0..j1-1 to one query's k + 1 best (d2, found at base..base+m-1, the farthest at slot);
    returns the new farthest slot. Distances first into a buffer (a loop the compiler vectorises), then the
    comparisons."""
    for t in range(j1 - j0):
        dx, dy, dz = X[j0 + t] - qx, Y[j0 + t] - qy, Z[j0 + t] - qz
        buffer[t] = dx * dx + dy * dy + dz * dz
    for t in range(j1 - j0):
        if buffer[t] < d2[slot]:
            d2[slot], found[slot] = buffer[t], j0 + t
            slot = _farthest_slot(d2, base, m)
    return slot


@njit(cache=True, nogil=True, inline="always")
def _box_gap2(lo, hi, node, x, y, z):
    """Squared distance from a point to a node's box (0 inside)."""
    return (max(0.0, lo[node, 0] - x, x - hi[node, 0]) ** 2 + max(0.0, lo[node, 1] - y, y - hi[node, 1]) ** 2
            + max(0.0, lo[node, 2] - z, z - hi[node, 2]) ** 2)


@njit(cache=True, nogil=True)
def _neighbourhoods_of_leaves(X, Y, Z, left, right, parent, start, end, lo, hi, order, leaves, k,
                              moments, farthest, members):
    m = k + 1
    largest = 0
    for leaf in leaves:
        largest = max(largest, end[leaf] - start[leaf])
    d2, found = np.empty(largest * m), np.empty(largest * m, np.int64)
    slots = np.empty(largest, np.int64)
    buffer = np.empty(X.shape[0])  # one subtree's points at most (a home subtree may hold many)
    nodes = left.shape[0]
    near, near_gap2 = np.empty(nodes, np.int64), np.empty(nodes)
    stack = np.empty(nodes, np.int64)
    for leaf in leaves:
        s, e = start[leaf], end[leaf]
        home = leaf
        while end[home] - start[home] < m:
            home = parent[home]
        hs, he = start[home], end[home]
        # 1. each point's first k + 1 from its home subtree; the leaf's bound is the largest (k + 1)-th distance
        bound2 = 0.0
        for q in range(s, e):
            base = (q - s) * m
            for c in range(m):
                j = hs + c
                dx, dy, dz = X[j] - X[q], Y[j] - Y[q], Z[j] - Z[q]
                d2[base + c], found[base + c] = dx * dx + dy * dy + dz * dz, j
            slot = _farthest_slot(d2, base, m)
            if d2[slot] > 0.0:  # else k + 1 twins already: nothing can come nearer (spares piles of duplicates)
                slot = _scan(X, Y, Z, hs + m, he, X[q], Y[q], Z[q], d2, found, base, m, slot, buffer)
            slots[q - s] = slot
            bound2 = max(bound2, d2[slot])
        # 2. the leaves outside home whose boxes lie within the bound of this leaf's box, nearest first
        count, top = 0, 1
        stack[0] = 0
        while top > 0:
            top -= 1
            node = stack[top]
            if start[node] >= hs and end[node] <= he:
                continue
            gap2 = 0.0
            for d in range(3):
                gap2 += max(0.0, lo[node, d] - hi[leaf, d], lo[leaf, d] - hi[node, d]) ** 2
            if gap2 > bound2:
                continue
            if left[node] == -1:
                near[count], near_gap2[count] = node, gap2
                count += 1
            else:
                stack[top], stack[top + 1] = left[node], right[node]
                top += 2
        for a in range(1, count):  # insertion sort: the list is short (about 30)
            node, gap2, b = near[a], near_gap2[a], a
            while b > 0 and near_gap2[b - 1] > gap2:
                near[b], near_gap2[b] = near[b - 1], near_gap2[b - 1]
                b -= 1
            near[b], near_gap2[b] = node, gap2
        # 3. each point against those leaves, then its neighbourhood's moments
        for q in range(s, e):
            qx, qy, qz = X[q], Y[q], Z[q]
            base, slot = (q - s) * m, slots[q - s]
            for c in range(count):
                node = near[c]
                if _box_gap2(lo, hi, node, qx, qy, qz) < d2[slot]:
                    slot = _scan(X, Y, Z, start[node], end[node], qx, qy, qz, d2, found, base, m, slot, buffer)
            nearest = base  # dropped: at distance 0 (the point itself, or a twin where the point was not kept)
            for c in range(base + 1, base + m):
                if d2[c] < d2[nearest]:
                    nearest = c
            mx = my = mz = 0.0
            for c in range(base, base + m):
                if c != nearest:
                    j = found[c]
                    mx += X[j] - qx
                    my += Y[j] - qy
                    mz += Z[j] - qz
            mx, my, mz = mx / k, my / k, mz / k
            xx = yy = zz = xy = xz = yz = 0.0
            point, t = order[q], 0
            for c in range(base, base + m):
                if c != nearest:
                    j = found[c]
                    ox, oy, oz = X[j] - qx - mx, Y[j] - qy - my, Z[j] - qz - mz
                    xx += ox * ox
                    yy += oy * oy
                    zz += oz * oz
                    xy += ox * oy
                    xz += ox * oz
                    yz += oy * oz
                    members[point, t] = order[j]
                    t += 1
            moments[point, 0], moments[point, 1], moments[point, 2] = xx, yy, zz
            moments[point, 3], moments[point, 4], moments[point, 5] = xy, xz, yz
            farthest[point] = np.sqrt(d2[slot])
