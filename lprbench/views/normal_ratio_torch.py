"""The exact normal ratio (lprbench.views.normal_ratio) in torch, k-NN included, so that it runs on a GPU.

Same definition, same numbers up to k-NN ties (tested on the CPU against the NumPy path). All on the points'
device, in float64, in tensor operations only (no per-point Python loop; nothing copied to the host before the
end but a few scalars: the cloud's extent, the fallback counts):
  1. the exact k + 1 nearest of every point (`nearest_neighbours`). The points are sorted along a Morton
     (Z-order) curve and cut into chunks of CHUNK consecutive points, each with its axis-aligned box. Each
     query chunk takes the PRESELECT chunks whose boxes are nearest its own box (its own first); each of its
     queries scans the CANDIDATE_CHUNKS of those whose boxes are nearest the query itself: distances from
     coordinate differences (not |q|^2 + |p|^2 - 2 q.p, which loses the last digits 100 m out), the k + 1
     smallest kept. CERTIFICATE: no point of a box is nearer a query than the box is, and the computed
     distances keep that order (each difference, square and sum is rounded the same way for points and boxes,
     and rounding is monotone); so where the (k + 1)-th distance found is <= the distance of the nearest box
     not scanned (the next by query-to-box distance, and the next by box-to-box distance beyond the
     preselection), the answer is an exact k + 1 nearest set — a point at exactly that distance may stand in
     for another, "up to ties", as in the NumPy path. The queries that fail it (`Neighbours.fallback`; 1,270 of
     the real OS2-128 scan's 119,682) scan WIDER times as many chunks, the nearest chosen among all chunks, under
     the same certificate; any that fail again (`Neighbours.brute_force`; none on the real scan) are answered
     by brute force over all points, exact by construction. The first of the k + 1 (the point itself, or an
     exact twin) is dropped, as released.
  2. the singular values of each centred k x 3 neighbour matrix (torch.linalg.svdvals, batched), from the
     neighbours' offsets to the query (small numbers: no cancellation against coordinates of hundreds of
     metres): the ratio largest / (smallest + 1e-5), 0.7 where the farthest neighbour is beyond max_distance.
  3. the released log scale, in float32 (the NumPy path's `log_scale`, `log_scale_torch`).
Cost: N x CANDIDATE_CHUNKS x CHUNK point distances (4.6e7 for a 120k-point scan, against 1.4e10 by brute
force), N x PRESELECT point-to-box distances (1.5e7), (N / CHUNK)^2 box-to-box ones (5.6e7: the one quadratic
term, cheap for a scan; 3.9e9 for a million-point submap), and for the F fallback queries F x (N / CHUNK +
WIDER x CANDIDATE_CHUNKS x CHUNK). Memory: every step works in blocks of about `block_elements` distances (at
least one chunk's, or one query's), beside the (N, k + 1) results.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from lprbench.views.normal_ratio import FAR_RATIO, LOG_HIGH, LOG_LOW, SV_EPS

CHUNK = 16  # points per Morton chunk
CANDIDATE_CHUNKS = 24  # chunks each query scans, its own included
PRESELECT = 128  # chunks, nearest the query's own by box distance, among which each query picks its candidates
WIDER = 4  # the queries that fail the certificate scan WIDER x CANDIDATE_CHUNKS chunks chosen among all
MORTON_BITS = 21  # bits per axis of the quantised coordinates (3 x 21 = 63: one int64 code)
# Candidate distances per block (float64), (CPU, CUDA): blocks that stay in a CPU's caches; fewer, larger
# kernels on a GPU (128 MiB per temporary).
BLOCK_ELEMENTS = (1 << 18, 1 << 24)


class Neighbours(NamedTuple):
    """The k + 1 nearest of every point, nearest first (the first is the point itself or an exact twin)."""
    indices: "torch.Tensor"  # (N, k + 1) int64  # noqa: F821
    d2: "torch.Tensor"  # (N, k + 1) float64 squared distances
    fallback: int  # queries that failed the first certificate (answered by the wider search)
    brute_force: int  # of those, queries that failed it again (answered by brute force over all points)


def normal_ratio_torch(xyz, k: int = 15, max_distance: float = 15.0, *, device: str | None = None,
                       block_elements: int | None = None) -> np.ndarray:
    """Per-point normal ratio on the 0-255 scale, (N,) float32 NumPy. xyz: (N, 3) NumPy or tensor, in metres;
    computed on `device` (default: the tensor's, or the CPU)."""
    return log_scale_torch(singular_value_ratio_torch(xyz, k, max_distance, device=device,
                                                      block_elements=block_elements)).cpu().numpy()


def log_scale_torch(ratio):
    """The NumPy path's `log_scale` in torch, in float32 on the ratios' device (torch's float32 log1p may round
    differently from NumPy's by an ulp)."""
    scaled = 255.0 * (ratio.float().log1p() - LOG_LOW) / (LOG_HIGH - LOG_LOW)
    return scaled.clamp_(0.0, 255.0)


def singular_value_ratio_torch(xyz, k: int = 15, max_distance: float = 15.0, *, device: str | None = None,
                               block_elements: int | None = None):
    """Per-point largest / (smallest + 1e-5) singular value, (N,) float64 tensor on the points' device; 0.7
    where the farthest neighbour is beyond max_distance or the cloud has fewer than k + 1 points."""
    import torch

    points = _as_points(xyz, device)
    n = points.shape[0]
    ratio = torch.full((n,), FAR_RATIO, dtype=torch.float64, device=points.device)
    if n <= k:  # nobody has k neighbours (the NumPy path's value too)
        return ratio
    block_elements = block_elements or BLOCK_ELEMENTS[points.device.type == "cuda"]
    found = nearest_neighbours(points, k + 1, block_elements=block_elements)
    size = max(1, block_elements // (k * 3))
    for start in range(0, n, size):
        rows = slice(start, start + size)
        offsets = points[found.indices[rows, 1:]] - points[rows, None, :]  # (B, k, 3)
        sv = torch.linalg.svdvals(offsets - offsets.mean(dim=1, keepdim=True))  # (B, 3), descending
        ratio[rows] = sv[:, 0] / (sv[:, -1] + SV_EPS)
    far = ~(found.d2[:, -1].sqrt() <= max_distance)
    return ratio.masked_fill_(far, FAR_RATIO)


def nearest_neighbours(points, take: int, *, chunk: int = CHUNK, candidate_chunks: int = CANDIDATE_CHUNKS,
                       preselect: int = PRESELECT, block_elements: int | None = None) -> Neighbours:
    """The exact `take` nearest (up to ties) of every point of points (N, 3) float64 tensor, N >= take, itself
    included, by the Morton-chunk search of the module docstring. block_elements: the most candidate
    distances held at once (default by device, BLOCK_ELEMENTS)."""
    import torch

    n, dev = points.shape[0], points.device
    if n < take:
        raise ValueError(f"{n} points: fewer than the {take} nearest asked for")
    if candidate_chunks * chunk < take:
        raise ValueError(f"{candidate_chunks} chunks of {chunk} points cannot hold the {take} nearest")
    block_elements = block_elements or BLOCK_ELEMENTS[dev.type == "cuda"]
    chunks = _Chunks(points, chunk)
    nc = chunks.count
    pre, m = min(preselect, nc), min(candidate_chunks, preselect, nc)
    parts = []
    per_block = max(1, block_elements // max(nc, chunk * pre, chunk * m * chunk))
    for block in torch.arange(nc, device=dev).split(per_block):
        # The `pre` chunks whose boxes are nearest the query chunk's (its own first): no point of any other
        # chunk is nearer any of its queries than the next box distance.
        box_d2 = _box_d2([a[block, None] for a in chunks.lo], [a[block, None] for a in chunks.hi], chunks.lo,
                         chunks.hi)  # (B, nc)
        box_d2[torch.arange(len(block), device=dev), block] = -1.0
        near_boxes = torch.topk(box_d2, min(pre + 1, nc), dim=1, largest=False)
        beyond = _next_or_inf(near_boxes.values, pre)  # (B,)
        queries = [a.view(nc, chunk)[block] for a in chunks.coords]  # 3 x (B, chunk)
        parts.append(chunks.scan(queries, block, near_boxes.indices[:, :pre], m, beyond, take))
    d2, found, certified = (chunks.to_input_order(torch.cat(p)) for p in zip(*parts))
    fallback = (~certified).nonzero().squeeze(1)
    forced = fallback[:0]
    if len(fallback):
        d2[fallback], found[fallback], certified = _wider_search(chunks, fallback, take, WIDER * m, block_elements)
        forced = fallback[~certified]
    if len(forced):
        d2[forced], found[forced] = _brute_force(points, forced, take, block_elements)
    return Neighbours(found, d2, int(len(fallback)), int(len(forced)))


def _wider_search(chunks: "_Chunks", queries, take: int, m: int, block_elements: int):
    """(squared distances, indices, certified) of the `take` nearest of the points `queries` among the m chunks
    nearest each by box distance, chosen among all chunks (for the queries that failed the first search)."""
    import torch

    m = min(m, chunks.count)
    dev = queries.device
    every = torch.arange(chunks.count, device=dev)
    slots = chunks.rank[queries]
    parts = [chunks.scan([a[s, None] for a in chunks.coords], s // chunks.size, every.expand(len(s), -1), m,
                         torch.full((len(s),), torch.inf, dtype=torch.float64, device=dev), take)
             for s in slots.split(max(1, block_elements // max(chunks.count, m * chunks.size)))]
    return tuple(torch.cat(p) for p in zip(*parts))


class _Chunks:
    """The points sorted along the Morton curve in chunks of `size`, the last padded with copies of the last
    point (its box unchanged); padded slots are never a candidate (infinite distance) nor a query (dropped).
    Coordinates are kept per axis (three contiguous vectors): gathers and differences stay contiguous."""

    def __init__(self, points, size: int):
        import torch

        n, dev = points.shape[0], points.device
        self.size, self.count, self.n = size, -(-n // size), n
        self.order = _morton_order(points)  # slot -> point, for the n first slots
        self.rank = torch.empty_like(self.order)  # point -> slot
        self.rank[self.order] = torch.arange(n, device=dev)
        self.slots = torch.cat([self.order, self.order[-1:].expand(self.count * size - n)])
        self.coords = [points[self.slots, a].contiguous() for a in range(3)]  # 3 x (count size,)
        self.lo = [c.view(self.count, size).amin(dim=1) for c in self.coords]  # 3 x (count,)
        self.hi = [c.view(self.count, size).amax(dim=1) for c in self.coords]
        self.padding = torch.arange(self.count * size, device=dev) >= n

    def scan(self, queries, own, chunks, m: int, beyond, take: int):
        """The `take` nearest of B groups of queries (3 x (B, G)) among the m of their group's candidate chunks
        (B, c) whose boxes are nearest each query (own (B,), the group's chunk, always among them), given that
        no chunk outside the candidates has a point nearer than beyond (B,): (squared distances (B G, take),
        point indices (B G, take), certified (B G,): no point left out is nearer than the last of them)."""
        import torch

        q = [a[:, :, None] for a in queries]  # (B, G, 1)
        box_d2 = _box_d2(q, q, [a[chunks][:, None] for a in self.lo], [a[chunks][:, None] for a in self.hi])
        box_d2.masked_fill_((chunks == own[:, None])[:, None], -1.0)  # (B, G, c)
        nearest = torch.topk(box_d2, min(m + 1, chunks.shape[1]), dim=2, largest=False)
        bound = torch.minimum(_next_or_inf(nearest.values, m), beyond[:, None]).flatten()
        scanned = torch.gather(chunks[:, None].expand_as(box_d2), 2, nearest.indices[..., :m]).flatten(0, 1)
        candidates = (scanned[:, :, None] * self.size + torch.arange(self.size, device=own.device)).flatten(1)
        d2 = _sum_of_squares([a[candidates] - b.reshape(-1, 1) for a, b in zip(self.coords, queries)])  # (B G, m size)
        d2.masked_fill_(self.padding[candidates], torch.inf)
        best = torch.topk(d2, take, dim=1, largest=False, sorted=True)
        return best.values, self.slots[torch.gather(candidates, 1, best.indices)], best.values[:, -1] <= bound

    def to_input_order(self, per_slot):
        """Rows per slot -> rows per point (row i: point i), padded slots dropped."""
        import torch

        out = torch.empty_like(per_slot[:self.n])
        out[self.order] = per_slot[:self.n]
        return out


def _next_or_inf(ascending, m: int):
    """Entry m along the last axis of ascending values (..., c), inf where there is none (c <= m)."""
    import torch

    if ascending.shape[-1] > m:
        return ascending[..., m]
    return torch.full(ascending.shape[:-1], torch.inf, dtype=ascending.dtype, device=ascending.device)


def _as_points(xyz, device):
    import torch

    if isinstance(xyz, torch.Tensor):
        return xyz.to(device=device or xyz.device, dtype=torch.float64)
    return torch.as_tensor(np.ascontiguousarray(xyz, dtype=np.float64), device=device or "cpu")


def _morton_order(points):
    """Permutation sorting the points along a Z-order curve of their coordinates quantised to MORTON_BITS bits
    per axis over the cloud's largest extent (near points mostly near in the order; exactness does not depend
    on it, only the work does)."""
    import torch

    lo = points.amin(dim=0)
    extent = float((points.amax(dim=0) - lo).max())
    scale = ((1 << MORTON_BITS) - 1) / extent if extent > 0 else 0.0
    q = ((points - lo) * scale).to(torch.int64).clamp_(0, (1 << MORTON_BITS) - 1)
    code = _spread_bits(q[:, 0]) | (_spread_bits(q[:, 1]) << 1) | (_spread_bits(q[:, 2]) << 2)
    return torch.sort(code, stable=True).indices


def _spread_bits(v):
    """The 21 low bits of v (int64) moved to every third bit position (bit i -> bit 3 i)."""
    for shift, mask in ((32, 0x1F00000000FFFF), (16, 0x1F0000FF0000FF), (8, 0x100F00F00F00F00F),
                        (4, 0x10C30C30C30C30C3), (2, 0x1249249249249249)):
        v = (v | (v << shift)) & mask
    return v


def _sum_of_squares(differences):
    """(dx dx + dy dy) + dz dz, in place over the three given tensors, in this one order for points and boxes
    alike: what makes the certificate hold for the computed distances (each step rounds monotonically, so a
    point's computed distance is never below its box's)."""
    d2 = differences[0].mul_(differences[0])
    for d in differences[1:]:
        d2.add_(d.mul_(d))
    return d2


def _box_d2(lo_a, hi_a, lo_b, hi_b):
    """Squared distances between boxes a and b, given per axis (3 x broadcastable tensors; a point is a box
    with lo = hi): per axis the gap lo_b - hi_a or lo_a - hi_b (at most one is positive), 0 where they
    overlap."""
    return _sum_of_squares([(lb - ha).clamp_(min=0).add_((la - hb).clamp_(min=0))
                            for la, ha, lb, hb in zip(lo_a, hi_a, lo_b, hi_b)])


def _brute_force(points, queries, take: int, block_elements: int):
    """The exact `take` nearest of points[queries] among all points, (Q, take) squared distances and indices,
    in blocks of queries."""
    import torch

    columns = [points[:, a] for a in range(3)]
    parts = [torch.topk(_sum_of_squares([c[None, :] - c[q, None] for c in columns]), take, dim=1, largest=False,
                        sorted=True)
             for q in queries.split(max(1, block_elements // points.shape[0]))]
    return torch.cat([p.values for p in parts]), torch.cat([p.indices for p in parts])
