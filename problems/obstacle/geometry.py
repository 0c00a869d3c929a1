"""Exact distances between oriented boxes, vectorised over many poses.

`box_distance(centre_a, rotation_a, half_a, centre_b, rotation_b, half_b)` is the Euclidean
distance between two solid boxes (m); when they overlap it is minus the penetration depth (the
shortest translation that separates them). Poses broadcast: centres (..., 3), rotations
(..., 3, 3) whose columns are the box axes in the common frame, half extents (3,).

Method (exact, no iteration):
- Overlap: the separating-axis test over the 15 candidate axes of two boxes (3 + 3 face
  normals, 9 edge-edge cross products). For convex polyhedra the smallest overlap over these
  axes is also the penetration depth.
- Separated: the closest pair of points of two disjoint convex polyhedra can always be slid,
  within the set of closest pairs, until one point is a vertex or both lie on edges. So the
  distance is the least of (a) each vertex of one box to the other solid box (a clamp in
  that box's frame) and (b) the 12 x 12 edge-edge segment distances.

`swept_min_distance` minimises the distance over a straight translation between two poses:
distance(A + s*d, B) for s in [0, 1] is convex in s (the distance from the point s*d to the
convex set B - A), so a bracketing grid search finds its minimum.
"""

from __future__ import annotations

import itertools

import numpy as np

# The 8 vertices of the unit cube [-1, 1]^3 and its 12 edges (pairs of vertex indices).
_SIGNS = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))
_EDGES = np.array([(i, j) for i in range(8) for j in range(i + 1, 8) if np.sum(_SIGNS[i] != _SIGNS[j]) == 1])
assert _EDGES.shape == (12, 2)


def box_vertices(centre: np.ndarray, rotation: np.ndarray, half: np.ndarray) -> np.ndarray:
    """(..., 8, 3) vertices of boxes (centre (..., 3), rotation (..., 3, 3), half (3,))."""
    local = _SIGNS * np.asarray(half, dtype=float)  # (8, 3)
    return np.asarray(centre)[..., None, :] + np.einsum("...ij,kj->...ki", rotation, local)


def point_box_distance(points: np.ndarray, centre: np.ndarray, rotation: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Distance (m) from points (..., k, 3) to solid boxes (centre (..., 3), ...); 0 inside."""
    local = np.einsum("...ji,...kj->...ki", rotation, points - np.asarray(centre)[..., None, :])
    excess = np.maximum(np.abs(local) - np.asarray(half, dtype=float), 0.0)
    return np.sqrt(np.sum(excess * excess, axis=-1))


def segment_distance(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Distance (m) between segments [p1, q1] and [p2, q2], arrays (..., 3), non-degenerate.

    The classic clamped closest-point computation: minimise over s, t in [0, 1] of
    |p1 + s d1 - p2 - t d2|; parallel segments take s = 0 first, which still yields a closest
    pair after the clamps."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = np.sum(d1 * d1, axis=-1)
    e = np.sum(d2 * d2, axis=-1)
    b = np.sum(d1 * d2, axis=-1)
    c = np.sum(d1 * r, axis=-1)
    f = np.sum(d2 * r, axis=-1)
    denom = a * e - b * b
    parallel = denom <= 1e-12 * a * e
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(parallel, 0.0, np.clip((b * f - c * e) / np.where(parallel, 1.0, denom), 0.0, 1.0))
        t = (b * s + f) / e
        s = np.where(t < 0.0, np.clip(-c / a, 0.0, 1.0), np.where(t > 1.0, np.clip((b - c) / a, 0.0, 1.0), s))
        t = np.clip(t, 0.0, 1.0)
    diff = r + s[..., None] * d1 - t[..., None] * d2
    return np.sqrt(np.sum(diff * diff, axis=-1))


def _sat_overlap(ca, Ra, ha, cb, Rb, hb) -> np.ndarray:
    """Smallest overlap (m) over the 15 separating-axis candidates; < 0 means separated."""
    # Axes: columns of Ra, Rb and their cross products, in the common frame.
    A = np.swapaxes(Ra, -1, -2)  # (..., 3, 3) rows: axes of a
    B = np.swapaxes(Rb, -1, -2)
    crosses = np.cross(A[..., :, None, :], B[..., None, :, :]).reshape(*A.shape[:-2], 9, 3)
    axes = np.concatenate([A, B, crosses], axis=-2)  # (..., 15, 3)
    norm = np.linalg.norm(axes, axis=-1)
    valid = norm > 1e-9  # parallel edges give no axis
    axes = axes / np.where(valid, norm, 1.0)[..., None]
    ra = np.sum(np.abs(np.einsum("...ki,...ji->...kj", axes, A)) * ha, axis=-1)
    rb = np.sum(np.abs(np.einsum("...ki,...ji->...kj", axes, B)) * hb, axis=-1)
    gap = np.abs(np.einsum("...ki,...i->...k", axes, cb - ca))
    overlap = np.where(valid, ra + rb - gap, np.inf)
    return np.min(overlap, axis=-1)


def _prepare(centre_a, rotation_a, half_a, centre_b, rotation_b, half_b):
    ca, Ra = np.asarray(centre_a, dtype=float), np.asarray(rotation_a, dtype=float)
    cb, Rb = np.asarray(centre_b, dtype=float), np.asarray(rotation_b, dtype=float)
    ha, hb = np.asarray(half_a, dtype=float), np.asarray(half_b, dtype=float)
    shape = np.broadcast_shapes(ca.shape[:-1], Ra.shape[:-2], cb.shape[:-1], Rb.shape[:-2])
    ca, cb = np.broadcast_to(ca, (*shape, 3)), np.broadcast_to(cb, (*shape, 3))
    Ra, Rb = np.broadcast_to(Ra, (*shape, 3, 3)), np.broadcast_to(Rb, (*shape, 3, 3))
    return shape, ca, Ra, ha, cb, Rb, hb


def _vertex_distance(ca, Ra, ha, cb, Rb, hb) -> np.ndarray:
    """Least distance from a vertex of either box to the other solid box (an upper bound)."""
    va, vb = box_vertices(ca, Ra, ha), box_vertices(cb, Rb, hb)
    return np.minimum(
        np.min(point_box_distance(va, cb, Rb, hb), axis=-1), np.min(point_box_distance(vb, ca, Ra, ha), axis=-1)
    )


def _support_edges(c, R, h, n, i):
    """The edge of box (c, R, h) along its axis i that lies furthest along direction n."""
    ks = [k for k in range(3) if k != i]
    base = c.copy()
    for k in ks:
        sign = np.where(np.einsum("...j,...j->...", R[..., :, k], n) < 0.0, -1.0, 1.0)
        base = base + (sign * h[k])[..., None] * R[..., :, k]
    half_edge = h[i] * R[..., :, i]
    return base - half_edge, base + half_edge


def box_distance(centre_a, rotation_a, half_a, centre_b, rotation_b, half_b) -> np.ndarray:
    """Signed distance (m) between solid boxes: > 0 apart, < 0 minus the penetration depth.

    Separated boxes: the least of the vertex-to-box distances and, for each of the 9 pairs of
    edge directions (i of A, j of B) that are not parallel, the distance between the two
    edges that support the boxes along n = a_i x b_j (oriented from A's centre toward B's).
    If the closest points lie inside two edges, n is their common normal and those edges lie
    in supporting planes, so they are the support edges (where two edges tie, sliding along
    the face reaches the other edge or a vertex at the same distance); every other closest
    pair reduces to a vertex. Every candidate is a true distance between points of the boxes,
    so the least is exact (checked against a QP and brute force in the tests)."""
    shape, ca, Ra, ha, cb, Rb, hb = _prepare(centre_a, rotation_a, half_a, centre_b, rotation_b, half_b)
    best = _vertex_distance(ca, Ra, ha, cb, Rb, hb)
    towards = cb - ca
    for i in range(3):
        for j in range(3):
            n = np.cross(Ra[..., :, i], Rb[..., :, j])
            if np.all(np.linalg.norm(n, axis=-1) < 1e-9):
                continue  # parallel edges: their closest pairs slide to a vertex
            n = np.where((np.einsum("...j,...j->...", n, towards) < 0.0)[..., None], -n, n)
            pa, qa = _support_edges(ca, Ra, ha, n, i)
            pb, qb = _support_edges(cb, Rb, hb, -n, j)
            best = np.minimum(best, segment_distance(pa, qa, pb, qb))
    overlap = _sat_overlap(ca, Ra, ha, cb, Rb, hb)
    return np.where(overlap >= 0.0, -np.maximum(overlap, 0.0), best)


def box_distance_enumerated(centre_a, rotation_a, half_a, centre_b, rotation_b, half_b) -> np.ndarray:
    """The same as `box_distance` by full enumeration (all 12 x 12 edge pairs): slower, for
    checking."""
    shape, ca, Ra, ha, cb, Rb, hb = _prepare(centre_a, rotation_a, half_a, centre_b, rotation_b, half_b)
    va, vb = box_vertices(ca, Ra, ha), box_vertices(cb, Rb, hb)
    ea0, ea1 = va[..., _EDGES[:, 0], :], va[..., _EDGES[:, 1], :]
    eb0, eb1 = vb[..., _EDGES[:, 0], :], vb[..., _EDGES[:, 1], :]
    edge = segment_distance(ea0[..., :, None, :], ea1[..., :, None, :], eb0[..., None, :, :], eb1[..., None, :, :])
    separated = np.minimum(_vertex_distance(ca, Ra, ha, cb, Rb, hb), np.min(edge.reshape(*shape, 144), axis=-1))
    overlap = _sat_overlap(ca, Ra, ha, cb, Rb, hb)
    return np.where(overlap >= 0.0, -np.maximum(overlap, 0.0), separated)


def swept_min_distance(
    start, end, rotation, half_a, centre_b, rotation_b, half_b, rounds: int = 4, points: int = 17
) -> np.ndarray:
    """Least distance (m) between box B and box A translated along the straight line from
    `start` to `end` (centres (k, 3)) with A's `rotation` (k, 3, 3) fixed.

    distance(A + s*(end - start), B), s in [0, 1], is convex in s (the distance from a point
    moving on a line to the convex set B - A), so the least of `points` evenly spaced values
    brackets the minimiser between its two neighbours; each round shrinks the bracket by
    (points - 1) / 2. With 4 rounds of 17 points the last grid step is 1.2e-4 of the chord,
    so the value is within 1 um of the minimum for chords up to 10 mm (the distance is
    1-Lipschitz in the translation). Values < 0 are penetration depths, not minimised further."""
    start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    rotation = np.asarray(rotation, dtype=float)
    k = start.shape[0]
    lo, hi = np.zeros(k), np.ones(k)
    grid = np.linspace(0.0, 1.0, points)
    best = np.full(k, np.inf)
    for _ in range(rounds):
        s = lo[:, None] + grid[None, :] * (hi - lo)[:, None]  # (k, points)
        centre = start[:, None, :] + s[..., None] * (end - start)[:, None, :]
        values = box_distance(centre, rotation[:, None], half_a, centre_b, rotation_b, half_b)
        i = np.argmin(values, axis=1)
        best = np.minimum(best, values[np.arange(k), i])
        step = (hi - lo) / (points - 1)
        lo, hi = np.maximum(s[np.arange(k), i] - step, 0.0), np.minimum(s[np.arange(k), i] + step, 1.0)
    return best
