"""The projection of Algorithm 1 lines 20-21: a reference step onto the static margins.

The constraint rows (clearance h_j, unit normal n_j, margin delta_j, share) are those the
navigation field writes (:mod:`derg_ros.core.navigation`); :func:`project_step_into` replaces
the Euler step s = Delta rho dt by its exact Euclidean projection onto the polyhedron
{s : n_j^T s >= -share_j max(h_j - delta_j, 0)}.
"""

from __future__ import annotations

import numpy as np

from derg_ros.core.compiled import inline_kernel, kernel


@kernel
def static_bound(h: float, margin: float, share: float) -> float:
    """b = -share max(h - delta, 0) [m] (<= 0): how far a step may move a reference towards
    constraint j, a share of its slack outside the static margin (:func:`project_step_into`)."""
    return -share * max(h - margin, 0.0)


@kernel
def largest_gap(s_x: float, s_y: float, s_z: float, bounds: np.ndarray,
                normals: np.ndarray, count: int) -> float:
    """max(0, max_j b_j - n_j^T s) over the first ``count`` rows: how far point s violates
    the half-spaces {x : n_j^T x >= b_j} (> 0: violated; a row with b_j = -inf holds no
    constraint)."""
    worst = 0.0
    for j in range(count):
        worst = max(worst, bounds[j] - (normals[j, 0] * s_x + normals[j, 1] * s_y
                                        + normals[j, 2] * s_z))
    return worst


PROJECTION_FREE, PROJECTION_EXACT, PROJECTION_HELD = 0, 1, 2
"""What :func:`project_step_into` did: the step met every half-space (unchanged); it was
replaced by its exact projection; no projection was found within the tolerance (numerically
degenerate normals) and the step was set to zero, the hold (never seen in a campaign)."""
FEASIBLE_GAP = 1e-12
"""A step whose largest half-space gap is at most this [m] is feasible."""
ENUMERATION_LIMIT = 5
"""The most candidate rows :func:`nearest_point_into` enumerates the faces of (25 faces);
past it, :func:`dual_projection_into`, which bench_peers.py ("exact projection methods")
found faster from 6 rows on (the D-ERG's steps rarely have more than 3)."""
DUAL_ITERATIONS = 8
"""Iterations per row that :func:`dual_projection_into` may take before it holds
(each adds or drops one active row; a few in all are usual)."""


@kernel
def _dot(a_x: float, a_y: float, a_z: float, b_x: float, b_y: float, b_z: float) -> float:
    return a_x * b_x + a_y * b_y + a_z * b_z


@kernel
def project_step_into(step: np.ndarray, cons_h: np.ndarray, cons_n: np.ndarray,
                      cons_m: np.ndarray, cons_s: np.ndarray, count: int) -> int:
    """Replace a reference step s (3,) by its Euclidean projection onto the polyhedron of
    the static margins, so that no margin delta is crossed; returns a ``PROJECTION_*`` code.

    Algorithm 1 lines 20-21 in discrete time (DESIGN.md, "Projection"). For every
    constraint j < ``count`` we require h_j + n_j^T s >= min(h_j, delta_j) scaled by
    ``share``:

        P = {s : n_j^T s >= b_j for all j},   b_j = -share_j max(h_j - delta_j, 0) <= 0,

    so a reference at or inside its margin loses the inward normal component of its step,
    and one outside the margin may not jump past it. Hence {h_j >= delta_j} is forward
    invariant for every j at once. Rows with h_j = +inf, or with a zero normal (coincident
    points: 0 >= b_j always holds), constrain nothing.

    The projection s* = argmin {||x - s|| : x in P} is computed exactly, in finitely many
    operations, with no sweep count, by :func:`nearest_point_into`. Every b_j <= 0, so 0
    is in P; hence ||s* - s|| <= ||s|| and ||s*|| <= 2 ||s||, and only the rows with
    -b_j <= 2 ||n_j|| ||s|| (those within a step of their margin) can be active at s*: the
    others cost one test each; k is rarely above 3. A step that already lies in P is
    returned as it is; one with no projection found is set to zero (the hold). Tested
    against an independent QP solution (Lawson and Hanson's least-distance program through
    NNLS) on random polyhedra (test_navigation.py).
    """
    bounds = np.empty(count)
    for j in range(count):
        bounds[j] = static_bound(cons_h[j], cons_m[j], cons_s[j]) if np.isfinite(
            cons_h[j]) else -np.inf
    s_x, s_y, s_z = step[0], step[1], step[2]
    code = nearest_point_into(step, bounds, cons_n, count,
                              2.0 * np.sqrt(_dot(s_x, s_y, s_z, s_x, s_y, s_z)))
    if code == PROJECTION_HELD:
        step[:] = 0.0
    return code


@kernel
def nearest_point_into(point: np.ndarray, bounds: np.ndarray, normals: np.ndarray,
                       count: int, reach: float) -> int:
    """Replace ``point`` s (3,) by its exact Euclidean projection onto the polyhedron
    P = {x : n_j^T x >= b_j, j < ``count``} (``bounds`` b_j, -inf for a row that holds no
    constraint; ``normals`` n_j); returns a ``PROJECTION_*`` code (``PROJECTION_HELD``:
    P is empty or its faces are numerically degenerate, and ``point`` is left as it is).

    By the KKT conditions s* - s = sum_j lambda_j n_j (lambda >= 0) over the rows active
    at s*, and by Caratheodory's theorem for cones the sum can be taken over a linearly
    independent subset A, |A| <= 3; s* is the projection of s onto the affine set
    {x : n_j^T x = b_j, j in A}. So s* is, among the projections of s onto the faces of
    one, two or three candidate rows with independent normals, the feasible one nearest to
    s (gaps at most :data:`FEASIBLE_GAP`). Candidates are the rows with
    -b_j <= ``reach`` ||n_j||, where ``reach`` bounds ||s*|| (:func:`project_step_into`:
    2 ||s||, as 0 is in P; +inf: every row, for a P that need not contain 0). With k
    candidates this is k + k(k-1)/2 + k(k-1)(k-2)/6 faces, each checked against the
    ``count`` rows: O(k^3 count). Past :data:`ENUMERATION_LIMIT` candidates the same
    projection is computed by the dual active-set method, :func:`dual_projection_into`.
    """
    s_x, s_y, s_z = point[0], point[1], point[2]
    if not largest_gap(s_x, s_y, s_z, bounds, normals, count) > FEASIBLE_GAP:
        return PROJECTION_FREE
    picked = np.empty(count, dtype=np.int64)
    k = 0
    for j in range(count):
        if not np.isfinite(bounds[j]):
            continue
        nn = _dot(normals[j, 0], normals[j, 1], normals[j, 2],
                  normals[j, 0], normals[j, 1], normals[j, 2])
        if nn > 1e-24 and -bounds[j] <= reach * np.sqrt(nn):
            picked[k] = j
            k += 1
    if k > ENUMERATION_LIMIT:
        return dual_projection_into(point, bounds, normals, count)
    return enumerated_projection_into(point, bounds, normals, count, picked, k)


@kernel
def enumerated_projection_into(point: np.ndarray, bounds: np.ndarray, normals: np.ndarray,
                               count: int, picked: np.ndarray, k: int) -> int:
    """The projection of :func:`nearest_point_into` by enumerating the faces of the ``k``
    candidate rows ``picked`` (same codes): the feasible face projection nearest to s."""
    s_x, s_y, s_z = point[0], point[1], point[2]
    best, found = np.inf, False
    b_x, b_y, b_z = 0.0, 0.0, 0.0
    for a in range(k):
        for c in range(a, k):
            for e in range(c, k):
                if (c == a) != (e == a):          # faces of sizes 1 (a = c = e), 2 (c = e)
                    continue                      # and 3 (a < c < e) only
                size = 1 if a == e else (2 if c == e else 3)
                ok, x_x, x_y, x_z = face_projection(s_x, s_y, s_z, bounds, normals,
                                                    picked[a], picked[c], picked[e], size)
                if not ok:
                    continue
                d = _dot(x_x - s_x, x_y - s_y, x_z - s_z, x_x - s_x, x_y - s_y, x_z - s_z)
                if d < best and not largest_gap(x_x, x_y, x_z, bounds, normals,
                                                count) > FEASIBLE_GAP:
                    best, found = d, True
                    b_x, b_y, b_z = x_x, x_y, x_z
    if not found:
        return PROJECTION_HELD
    point[0], point[1], point[2] = b_x, b_y, b_z
    return PROJECTION_EXACT


@kernel
def face_projection(s_x: float, s_y: float, s_z: float, bounds: np.ndarray,
                    normals: np.ndarray, ja: int, jc: int, je: int, size: int
                    ) -> tuple[bool, float, float, float]:
    """(independent, x): the projection x of s onto {x : n_j^T x = b_j} for the first
    ``size`` of rows (ja, jc, je) (:func:`nearest_point_into`); False where their normals
    are (numerically) dependent."""
    n1 = (normals[ja, 0], normals[ja, 1], normals[ja, 2])
    n2 = (normals[jc, 0], normals[jc, 1], normals[jc, 2])
    n3 = (normals[je, 0], normals[je, 1], normals[je, 2])
    r1 = bounds[ja] - _dot(*n1, s_x, s_y, s_z)
    if size == 1:                                  # x = s + r1 n1 / ||n1||^2
        scale = r1 / _dot(*n1, *n1)
        return True, s_x + scale * n1[0], s_y + scale * n1[1], s_z + scale * n1[2]
    r2 = bounds[jc] - _dot(*n2, s_x, s_y, s_z)
    g11, g12, g22 = _dot(*n1, *n1), _dot(*n1, *n2), _dot(*n2, *n2)
    if size == 2:                                  # x = s + N^T lambda, (N N^T) lambda = r
        det = g11 * g22 - g12 * g12
        if not det > 1e-12 * g11 * g22:
            return False, 0.0, 0.0, 0.0
        l1, l2 = (g22 * r1 - g12 * r2) / det, (g11 * r2 - g12 * r1) / det
        return (True, s_x + l1 * n1[0] + l2 * n2[0], s_y + l1 * n1[1] + l2 * n2[1],
                s_z + l1 * n1[2] + l2 * n2[2])
    # Three independent normals: the face is the single point N x = b, x = s + N^-1 r.
    c23 = (n2[1] * n3[2] - n2[2] * n3[1], n2[2] * n3[0] - n2[0] * n3[2],
           n2[0] * n3[1] - n2[1] * n3[0])
    c31 = (n3[1] * n1[2] - n3[2] * n1[1], n3[2] * n1[0] - n3[0] * n1[2],
           n3[0] * n1[1] - n3[1] * n1[0])
    c12 = (n1[1] * n2[2] - n1[2] * n2[1], n1[2] * n2[0] - n1[0] * n2[2],
           n1[0] * n2[1] - n1[1] * n2[0])
    det = _dot(*n1, *c23)
    if not abs(det) > 1e-6 * np.sqrt(g11 * g22 * _dot(*n3, *n3)):
        return False, 0.0, 0.0, 0.0
    r3 = bounds[je] - _dot(*n3, s_x, s_y, s_z)
    return (True, s_x + (r1 * c23[0] + r2 * c31[0] + r3 * c12[0]) / det,
            s_y + (r1 * c23[1] + r2 * c31[1] + r3 * c12[1]) / det,
            s_z + (r1 * c23[2] + r2 * c31[2] + r3 * c12[2]) / det)


@inline_kernel
def _most_violated(bounds: np.ndarray, normals: np.ndarray, count: int, x_x: float,
                   x_y: float, x_z: float) -> int:
    """The row of the first ``count`` whose half-space n^T x >= b the point x violates
    most (by more than :data:`FEASIBLE_GAP`); -1 when x is in all of them (rows with a
    non-finite bound are off)."""
    p, worst = -1, FEASIBLE_GAP
    for j in range(count):
        if not np.isfinite(bounds[j]):
            continue
        gap = bounds[j] - _dot(normals[j, 0], normals[j, 1], normals[j, 2], x_x, x_y, x_z)
        if gap > worst:
            p, worst = j, gap
    return p


@inline_kernel
def _outside_span(normals: np.ndarray, active: np.ndarray, size: int, n_x: float,
                  n_y: float, n_z: float, r: np.ndarray) -> tuple[float, float, float]:
    """z = n_p - N r, the part of n_p outside the span of the ``size`` active normals N,
    with r = (N^T N)^-1 N^T n_p written into ``r``."""
    z_x, z_y, z_z = n_x, n_y, n_z
    if size > 0:
        gram = np.empty((size, size))
        rhs = np.empty(size)
        for a in range(size):
            ja = active[a]
            rhs[a] = _dot(normals[ja, 0], normals[ja, 1], normals[ja, 2], n_x, n_y, n_z)
            for c in range(size):
                jc = active[c]
                gram[a, c] = _dot(normals[ja, 0], normals[ja, 1], normals[ja, 2],
                                  normals[jc, 0], normals[jc, 1], normals[jc, 2])
        sol = np.linalg.solve(gram, rhs)
        for a in range(size):
            ja = active[a]
            r[a] = sol[a]
            z_x -= sol[a] * normals[ja, 0]
            z_y -= sol[a] * normals[ja, 1]
            z_z -= sol[a] * normals[ja, 2]
    return z_x, z_y, z_z


@kernel
def dual_projection_into(point: np.ndarray, bounds: np.ndarray, normals: np.ndarray,
                         count: int) -> int:
    """The projection of :func:`nearest_point_into` (same arguments and codes) by
    Goldfarb and Idnani's dual active-set method (1983, "A numerically stable dual method
    for solving strictly convex quadratic programs", Math. Programming 27, section 3) for
    the objective ||x - s||^2 / 2 (Hessian I): O(count) per iteration.

    Start at x = s with no active row. Take the most violated row p; with N the active
    normals, step along z = n_p - N r (r = (N^T N)^-1 N^T n_p, the part of n_p outside
    their span) while the active multipliers u - t r stay >= 0: the full step
    t = (b_p - n_p^T x) / z^T n_p makes p active; a shorter one drops the active row whose
    multiplier reaches 0 first, and p is taken again. With z = 0 and no r_j > 0, P is
    empty (held). The dual objective rises at every step, so the method ends in finitely
    many; at most 3 rows (independent normals) are active in 3-D.
    """
    x_x, x_y, x_z = point[0], point[1], point[2]
    active = np.empty(3, dtype=np.int64)
    mult = np.zeros(3)
    size = 0
    for step in range(DUAL_ITERATIONS * (count + 1)):
        p = _most_violated(bounds, normals, count, x_x, x_y, x_z)
        if p < 0:
            if step == 0:
                return PROJECTION_FREE                 # s is in P
            point[0], point[1], point[2] = x_x, x_y, x_z
            return PROJECTION_EXACT
        u_p = 0.0
        while True:                                    # add row p, dropping rows if needed
            n_x, n_y, n_z = normals[p, 0], normals[p, 1], normals[p, 2]
            r = np.zeros(3)
            z_x, z_y, z_z = _outside_span(normals, active, size, n_x, n_y, n_z, r)
            zz = _dot(z_x, z_y, z_z, n_x, n_y, n_z)
            nn = _dot(n_x, n_y, n_z, n_x, n_y, n_z)
            independent = size < 3 and zz > 1e-12 * nn     # 3 rows span the space
            gap = bounds[p] - _dot(n_x, n_y, n_z, x_x, x_y, x_z)
            t_full = gap / zz if independent else np.inf
            t_drop, drop = np.inf, -1
            for a in range(size):
                if r[a] > 1e-14 and mult[a] / r[a] < t_drop:
                    t_drop, drop = mult[a] / r[a], a
            t = min(t_full, t_drop)
            if not np.isfinite(t):
                return PROJECTION_HELD                 # P is empty
            if independent:
                x_x += t * z_x
                x_y += t * z_y
                x_z += t * z_z
            for a in range(size):
                mult[a] -= t * r[a]
            u_p += t
            if t_full <= t_drop:                       # p becomes active
                active[size], mult[size] = p, u_p
                size += 1
                break
            for a in range(drop, size - 1):            # drop the row whose multiplier is 0
                active[a], mult[a] = active[a + 1], mult[a + 1]
            size -= 1
    return PROJECTION_HELD
