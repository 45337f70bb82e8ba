"""The convex criteria as QPs and conic programs, formulated once for every convex backend (docs/spec.md section 4).

Canonical form (OSQP's):  minimise 1/2 x^T P x + q^T x + const  subject to  l <= A x <= u,
with x = [tau, (w), (t)] and P diagonal. The sparsity pattern of P and A depends only on the *structure*
(m, criterion, delta > 0), never on the data, so a solver set up once can be updated in place
(OSQP update(Px=, Ax=, q=, l=, u=); Clarabel update(P=, A=, q=, b=)).

Energy. Write A_delta(x) = min_w |x - w| + w^2 / (2 delta), the Moreau envelope of |.| (A_0 = |.|):
A_delta(x) = x^2 / (2 delta) for |x| <= delta, |x| - delta/2 outside. Then the spec's smoothings are

    |x|_delta = A_delta(x) + delta/2,
    s_delta(y) = min_z [z]+ + (y + delta - z)^2 / (4 delta)      (the envelope of [.]+ of width 2 delta,
               = A_delta(y)/2 + y/2 + delta/4                      shifted by delta),

and, because A_delta is even, |qd| s_delta(sign(qd) tau) = |qd| A_delta(tau)/2 + qd tau/2 + |qd| delta/4.
So each joint's smoothed power is ONE envelope of |.|:

    P_j = kb tau^2 + c_j A_delta(tau) + (qd/2) tau + ka delta/2 + |qd| delta/4,   c_j = ka + |qd|/2,

lifted with w_j (the envelope's quadratic part) and t_j >= |tau_j - w_j|:

    c_j A_delta(tau_j) = min { c_j t_j + c_j w_j^2 / (2 delta) : -t_j <= tau_j - w_j <= t_j }.

w_j is bounded to [-delta, delta] and t_j to [0, T_j], T_j = max(|l_j|, |u_j|) + 2 delta + 1 (never active:
the minimiser has w = clip(tau, +-delta) and t = |tau - w| <= max(|l_j|, |u_j|) + delta); the bounds keep the
optimal set bounded when c_j = 0. delta = 0 drops w (the exact criterion, |.| lifted by t alone).

Barrier (feasible_zone, energy_zone): 1/g_j with g_j = (u_j - tau_j)(tau_j - l_j). Conic (Clarabel):
z_j >= 1/g_j  <=>  s_j^2 <= g_j, v_j s_j >= 1, z_j >= v_j^2, three second-order cones of dimension 3:

    ||(2 s_j, u_j + l_j - 2 tau_j)|| <= u_j - l_j,   ||(2, v_j - s_j)|| <= v_j + s_j,   ||(2 v_j, z_j - 1)|| <= z_j + 1.

QP-only solvers solve the barrier criteria by sequential QP (solvers.sqp) on the criterion's second-order
model, added to this layout's diagonal P and linear q on the tau block, in the step from the current iterate.

Friction circles (traction.model = "circle", AllocationProblem.contact): ||(tau_a / r, tau_b / b)|| <= mu N
per wheel. Conic (Clarabel): one second-order cone of dimension 3 per wheel, (mu N, tau_a / r, tau_b / b) =
b - A x. QP: the inscribed regular k-gon (k = options.polygon_sides), k rows per wheel
-(n_j,a tau_a / r + n_j,b tau_b / b) >= -cos(pi / k) mu N, appended after every other row (kind "lower").
The coefficients 1/r, 1/b are data (filled per step), so a layout depends on the joints the circles touch
and k only.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike

from allocator.criteria import CRITERIA, Criterion
from allocator.feasibility import closest_wrench, strictly_feasible_point
from allocator.problem import AllocationProblem, Solution, max_abs
from allocator.separable import energy_terms
from allocator.traction import gauge, polygon_normals

INF = np.inf


# --- the smoothing identities (used by the layout and checked by tests) ------------------------------
def envelope_abs(x: ArrayLike, delta: float) -> np.ndarray:
    """A_delta(x) = min_w |x - w| + w^2/(2 delta): x^2/(2 delta) inside [-delta, delta], |x| - delta/2 outside."""
    x = np.asarray(x, dtype=float)
    if delta <= 0:
        return np.abs(x)
    ax = np.abs(x)
    return np.where(ax <= delta, x * x / (2 * delta), ax - delta / 2)


def energy_coefficients(crit: Criterion) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-joint (kb, c, lin) with P_j(tau) = kb tau^2 + c A_delta(tau) + lin tau + const_j (energy_constant):
    allocator.separable's energy terms (A_delta = s_delta - delta / 2 outside the smoothing zone)."""
    return energy_terms(crit)


def energy_constant(crit: Criterion) -> float:
    """sum_j const_j of energy_coefficients' split: kappa_a,j delta/2 + |qd_j| delta/4 (0 for delta = 0)."""
    d = crit.delta
    if d <= 0:
        return 0.0
    return float((crit.kappa_a * (d / 2) + crit.abs_joint_velocity * (d / 4)).sum())


def zone_weight(crit: Criterion) -> float:
    """The weight of the barrier term (energy_zone's w; 1 for feasible_zone)."""
    return crit.barrier_weight


def has_energy(name: str) -> bool:
    return CRITERIA[name].energy


def is_barrier(name: str) -> bool:
    """A convex barrier criterion (the non-convex `paper` is refused by check_convex before this matters)."""
    info = CRITERIA[name]
    return info.barrier and info.convex


# --- the layout: one fixed pattern per structure -----------------------------------------------------
@dataclass
class Layout:
    """Index map and fixed sparsity of the QP for (m, criterion, smooth) (+ the barrier cones if conic)."""

    m: int
    name: str
    smooth: bool  # delta > 0 (energy criteria only)
    conic: bool  # barrier as second-order cones (Clarabel) rather than a QP model (SQP)
    contact: tuple = ()  # friction circles: ((rolling joint, steering joint), ...) per contact wheel
    polygon: int = 0  # 0: the circles as second-order cones (conic form only); k >= 3: inscribed k-gons

    def __post_init__(self) -> None:
        m = self.m
        self.quadratic = CRITERIA[self.name].quadratic
        self.energy = has_energy(self.name)
        self.barrier = is_barrier(self.name)
        k = m
        self.i_w = self.i_t = self.i_s = self.i_v = self.i_z = None
        if self.energy:
            if self.smooth:
                self.i_w, k = k, k + m
            self.i_t, k = k, k + m
        if self.barrier and self.conic:
            self.i_s, k = k, k + m
            self.i_v, k = k, k + m
            self.i_z, k = k, k + m
        self.nx = k
        self._build_pattern()

    def _build_pattern(self):
        m = self.m
        rows, cols = [], []
        kinds = []  # per linear row: "eq", "box" (one variable, range) or "lower" (general, >= l)
        box_var = []  # for "box" rows: the variable

        def add(r, c):
            rows.append(r)
            cols.append(c)

        r = 0
        # C^T tau = F: three rows, entries kept even where C has exact zeros (the pattern is fixed)
        for i in range(3):
            for j in range(m):
                add(r + i, j)
        kinds += ["eq"] * 3
        box_var += [-1] * 3
        r = 3
        # tau box
        for j in range(m):
            add(r + j, j)
        kinds += ["box"] * m
        box_var += list(range(m))
        r += m
        if self.energy:
            iw, it = self.i_w, self.i_t
            # t_j + tau_j - w_j >= 0 and t_j - tau_j + w_j >= 0
            for _sign in (1, -1):  # the two rows have the same pattern
                for j in range(m):
                    add(r + j, j)
                    if self.smooth:
                        add(r + j, iw + j)
                    add(r + j, it + j)
                kinds += ["lower"] * m
                box_var += [-1] * m
                r += m
            if self.smooth:
                for j in range(m):
                    add(r + j, iw + j)
                kinds += ["box"] * m
                box_var += [iw + j for j in range(m)]
                r += m
            for j in range(m):
                add(r + j, it + j)
            kinds += ["box"] * m
            box_var += [it + j for j in range(m)]
            r += m
        self.n_base = r
        self.K = len(self.contact)
        if self.K and self.polygon:
            # -(n_j,a tau_a / r + n_j,b tau_b / b) >= -cos(pi/k) mu N: k rows per wheel, two entries each
            for (ja, jb) in self.contact:
                for _ in range(self.polygon):
                    add(r, ja)
                    add(r, jb)
                    r += 1
                    kinds.append("lower")
                    box_var.append(-1)
        self.n_lin = r
        self.kinds = np.array(kinds)
        self.box_var = np.array(box_var)
        # CSC pattern; keep a map from (row, col) entry order to CSC data positions
        rows = np.array(rows)
        cols = np.array(cols)
        order = np.lexsort((rows, cols))  # by column, then row
        self.A_rows, self.A_cols = rows[order], cols[order]
        self.nnz = len(order)
        indptr = np.zeros(self.nx + 1, dtype=np.int64)
        np.add.at(indptr, self.A_cols + 1, 1)
        self.A_indptr = np.cumsum(indptr)
        self._pos = {(int(a), int(b)): k for k, (a, b) in enumerate(zip(self.A_rows, self.A_cols))}
        # positions of the C^T block and of the coefficient entries, as index arrays
        self.pos_CT = np.array([[self._pos[(i, j)] for i in range(3)] for j in range(m)])  # (m, 3)
        self.A_template = np.zeros(self.nnz)
        for (rr, cc), k in self._pos.items():
            if rr < 3 or rr >= self.n_base:
                continue
            self.A_template[k] = self._coef(rr, cc)
        if self.K and self.polygon:
            p = self.polygon
            self.poly_normals, self.poly_apothem = polygon_normals(p)
            self.pos_poly = np.array([[[self._pos[(self.n_base + k * p + j, self.contact[k][c])] for c in range(2)]
                                       for j in range(p)] for k in range(self.K)])  # (K, p, 2)
        # row bounds that never change (the |.| lifting rows: [0, inf]; the lower end of t's range: 0)
        self._lo_template = np.zeros(self.n_lin)
        self._up_template = np.full(self.n_lin, INF)
        self._zeros = np.zeros(self.m)  # cost's blocks without a term (read, never written)
        self._zeros.flags.writeable = False
        self._kept_bounds: tuple | None = None  # row_bounds' last (lower, upper, delta, l, u), for read-only limits
        self.P_indptr = np.arange(self.nx + 1, dtype=np.int64)
        self.P_indices = np.arange(self.nx, dtype=np.int64)

    def _coef(self, r, c):
        """Constant coefficients of every row but C^T's."""
        m = self.m
        if r < 3 + m:
            return 1.0  # tau box
        if not self.energy:
            raise AssertionError
        k = r - 3 - m
        if k < 2 * m:
            sgn = 1.0 if k < m else -1.0
            if c < m:
                return sgn
            if self.smooth and self.i_w <= c < self.i_w + m:
                return -sgn
            return 1.0  # t
        return 1.0  # w or t box

    # --- data -----------------------------------------------------------------------------------
    def T(self, lower: np.ndarray, upper: np.ndarray, delta: float) -> np.ndarray:
        """T_j, the t_j's upper bound: max(|l_j|, |u_j|) (l <= u) + 2 delta + 1 (never active; no reduction)."""
        return np.maximum(upper, -lower) + (2 * delta + 1.0)

    def fill(self, p: AllocationProblem) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Px (diagonal), q, A data, l, u for problem p (for barrier criteria on a non-conic layout: the energy
        part only; solvers.sqp adds its barrier model per iteration). The objective's constant: constant(p)."""
        Px, q = self.cost(p)
        Ax = self.A_template.copy()
        Ax[self.pos_CT] = p.C
        if self.K and self.polygon:
            Ax[self.pos_poly] = -self.poly_normals[None, :, :] * p.contact.inv_lever[:, None, :]
        lo, up = self.row_bounds(p)
        lo, up = lo.copy(), up.copy()
        lo[:3] = up[:3] = p.wrench
        return Px, q, Ax, lo, up

    def cost(self, p: AllocationProblem) -> tuple[np.ndarray, np.ndarray]:
        """fill's Px (the diagonal of P) and q, new arrays: per block of variables (tau, w, t, then the cones'
        s, v, z), each joined once."""
        m = self.m
        crit = p.criterion
        zero = self._zeros
        P_tau = 2.0 * crit.weights if self.quadratic else zero
        q_tau = zero
        P_parts, q_parts = [P_tau], [q_tau]
        if self.energy:
            kb, c, lin = energy_coefficients(crit)
            P_parts[0] = P_tau + 2.0 * kb if self.quadratic else 2.0 * kb
            q_parts[0] = lin
            if self.smooth:  # w
                P_parts.append(c / crit.delta)
                q_parts.append(zero)
            P_parts.append(zero)  # t
            q_parts.append(c)
        if self.barrier and self.conic:  # s, v, z
            P_parts += [zero, zero, zero]
            q_parts += [zero, zero, np.full(m, zone_weight(crit))]
        return np.concatenate(P_parts), np.concatenate(q_parts)

    def row_bounds(self, p: AllocationProblem) -> tuple[np.ndarray, np.ndarray]:
        """l, u of every row but C^T tau = F's (rows 0-2: 0 and inf here, the wrench in fill): the torque
        limits, the lifting's ranges and the polygons' rows. Not to be written to.

        They depend only on the limits, delta and the polygons. For limits that cannot change (read-only
        arrays: the robot's static limits, which a control loop's steps share) and no polygons, the last
        ones are kept and handed out again while the same arrays come (one entry, replaced whole, so that
        threads sharing the layout each see a consistent one)."""
        lower, upper, delta = p.lower, p.upper, p.criterion.delta
        kept = self._kept_bounds
        if kept is not None and kept[0] is lower and kept[1] is upper and kept[2] == delta:
            return kept[3], kept[4]
        m = self.m
        lo = self._lo_template.copy()
        up = self._up_template.copy()
        lo[3:3 + m], up[3:3 + m] = lower, upper
        if self.K and self.polygon:
            lo[self.n_base:] = np.repeat(-self.poly_apothem * p.contact.bound, self.polygon)
        if self.energy:
            r = 3 + 3 * m
            if self.smooth:
                lo[r:r + m], up[r:r + m] = -delta, delta
                r += m
            up[r:r + m] = self.T(lower, upper, delta)
        if not (self.K or lower.flags.writeable or upper.flags.writeable):
            lo.flags.writeable = up.flags.writeable = False
            self._kept_bounds = (lower, upper, delta, lo, up)
        return lo, up

    def constant(self, p: AllocationProblem) -> float:
        """The constant of fill(p)'s objective: 1/2 x^T P x + q^T x + constant(p) is the criterion's value."""
        return energy_constant(p.criterion) if self.energy else 0.0

    def P_matrix(self, Px: np.ndarray) -> sp.csc_matrix:
        return sp.csc_matrix((Px, self.P_indices, self.P_indptr), shape=(self.nx, self.nx))

    def A_matrix(self, Ax: np.ndarray) -> sp.csc_matrix:
        return sp.csc_matrix((Ax, self.A_rows, self.A_indptr), shape=(self.n_lin, self.nx))

    def objective(self, x: np.ndarray, Px: np.ndarray, q: np.ndarray, const: float) -> float:
        return float(0.5 * np.sum(Px * x * x) + q @ x + const)

    # --- conic form (Clarabel): A_c x + s = b, s in K ---------------------------------------------
    def conic_data(self, p: AllocationProblem, Px: np.ndarray, q: np.ndarray, Ax: np.ndarray, lo: np.ndarray,
                   up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(A_c as CSC data in a fixed pattern, b, cones spec) from the canonical form, plus barrier cones.

        Rows, in order: zero cone (C^T tau = F); nonnegative cone (box rows as two one-sided rows, general
        rows as -a^T x <= -l); second-order cones (3 per joint for the barrier). Pattern depends only on
        the structure.
        """
        cp = self.conic_pattern
        Acx = np.empty(cp["nnz"])
        Acx[cp["src_idx"] >= 0] = Ax[cp["src_idx"][cp["src_idx"] >= 0]] * cp["src_sign"][cp["src_idx"] >= 0]
        const_mask = cp["src_idx"] < 0
        Acx[const_mask] = cp["const_val"][const_mask]
        b = np.empty(cp["nrows"])
        b[cp["b_src_lo"] >= 0] = 0.0
        sel_up = cp["b_up"] >= 0
        b[sel_up] = up[cp["b_up"][sel_up]]
        sel_lo = cp["b_lo"] >= 0
        b[sel_lo] = -lo[cp["b_lo"][sel_lo]]
        if self.barrier:
            m = self.m
            r0 = cp["soc_start"]
            blocks = np.zeros((m, 9))
            blocks[:, 0] = p.upper - p.lower
            blocks[:, 1] = 0.0
            blocks[:, 2] = p.upper + p.lower
            blocks[:, 3] = 0.0
            blocks[:, 4] = 2.0
            blocks[:, 5] = 0.0
            blocks[:, 6] = 1.0
            blocks[:, 7] = 0.0
            blocks[:, 8] = -1.0
            b[r0:r0 + 9 * m] = blocks.ravel()
        if self.K and not self.polygon:
            r1 = cp["contact_start"]
            b[r1:r1 + 3 * self.K:3] = p.contact.bound
            b[r1 + 1:r1 + 3 * self.K:3] = 0.0
            b[r1 + 2:r1 + 3 * self.K:3] = 0.0
            Acx[cp["pos_contact"]] = -p.contact.inv_lever
        return Acx, b

    @cached_property
    def conic_pattern(self) -> dict:
        """Row-by-row description of the conic constraint matrix, built once per structure."""
        A = self.A_matrix(np.arange(self.nnz, dtype=float) + 1.0).tocsr()  # data = 1 + position in Ax
        entries = []  # (row, col, src_idx, sign, const)
        b_up, b_lo = [], []
        r = 0
        # zero cone: C^T tau = F  (A x + s = u, s = 0)
        eq = np.flatnonzero(self.kinds == "eq")
        for i in eq:
            for k in range(A.indptr[i], A.indptr[i + 1]):
                entries.append((r, A.indices[k], int(A.data[k]) - 1, 1.0, 0.0))
            b_up.append(i)
            b_lo.append(-1)
            r += 1
        n_zero = r
        for i in range(self.n_lin):
            kind = self.kinds[i]
            if kind == "eq":
                continue
            if kind == "box":
                # a x <= u  and  -a x <= -l
                for sgn, is_up in ((1.0, True), (-1.0, False)):
                    for k in range(A.indptr[i], A.indptr[i + 1]):
                        entries.append((r, A.indices[k], int(A.data[k]) - 1, sgn, 0.0))
                    b_up.append(i if is_up else -1)
                    b_lo.append(-1 if is_up else i)
                    r += 1
            else:  # lower: -a x <= -l
                for k in range(A.indptr[i], A.indptr[i + 1]):
                    entries.append((r, A.indices[k], int(A.data[k]) - 1, -1.0, 0.0))
                b_up.append(-1)
                b_lo.append(i)
                r += 1
        n_nonneg = r - n_zero
        soc_start = r
        if self.barrier:
            m = self.m
            for j in range(m):
                s, v, z = self.i_s + j, self.i_v + j, self.i_z + j
                # SOC1: (u - l, 2 s, u + l - 2 tau) = b - A x
                entries += [(r + 1, s, -1, 1.0, -2.0), (r + 2, j, -1, 1.0, 2.0)]
                # SOC2: (v + s, 2, v - s)
                entries += [(r + 3, v, -1, 1.0, -1.0), (r + 3, s, -1, 1.0, -1.0),
                            (r + 5, v, -1, 1.0, -1.0), (r + 5, s, -1, 1.0, 1.0)]
                # SOC3: (z + 1, 2 v, z - 1)
                entries += [(r + 6, z, -1, 1.0, -1.0), (r + 7, v, -1, 1.0, -2.0), (r + 8, z, -1, 1.0, -1.0)]
                r += 9
                b_up += [-1] * 9
                b_lo += [-1] * 9
        contact_start = r
        contact_cells = []
        if self.K and not self.polygon:
            # (mu N, tau_a / r, tau_b / b) = b - A x: rows r (no entry), r + 1 and r + 2 (-1/r, -1/b: data)
            for (ja, jb) in self.contact:
                entries += [(r + 1, ja, -1, 1.0, 0.0), (r + 2, jb, -1, 1.0, 0.0)]
                contact_cells.append(((r + 1, ja), (r + 2, jb)))
                r += 3
                b_up += [-1] * 3
                b_lo += [-1] * 3
        nrows = r
        ent = sorted(entries, key=lambda e: (e[1], e[0]))
        rows = np.array([e[0] for e in ent], dtype=np.int64)
        cols = np.array([e[1] for e in ent], dtype=np.int64)
        indptr = np.zeros(self.nx + 1, dtype=np.int64)
        np.add.at(indptr, cols + 1, 1)
        where = {(int(a), int(b)): k for k, (a, b) in enumerate(zip(rows, cols))}
        pos_contact = np.array([[where[cell] for cell in pair] for pair in contact_cells], dtype=np.int64)
        return {
            "contact_start": contact_start, "pos_contact": pos_contact.reshape(-1, 2),
            "nnz": len(ent), "rows": rows, "indptr": np.cumsum(indptr), "nrows": nrows,
            "src_idx": np.array([e[2] for e in ent], dtype=np.int64),
            "src_sign": np.array([e[3] for e in ent]), "const_val": np.array([e[4] for e in ent]),
            "b_up": np.array(b_up, dtype=np.int64), "b_lo": np.array(b_lo, dtype=np.int64),
            "b_src_lo": np.full(nrows, -1, dtype=np.int64),
            "n_zero": n_zero, "n_nonneg": n_nonneg, "soc_start": soc_start,
            "n_soc": (nrows - soc_start) // 3,
        }

    def conic_A_matrix(self, Acx: np.ndarray) -> sp.csc_matrix:
        cp = self.conic_pattern
        return sp.csc_matrix((Acx, cp["rows"], cp["indptr"]), shape=(cp["nrows"], self.nx))

    # --- qpsolvers form: min 1/2 x'Px + q'x, G x <= h, A x = b, lb <= x <= ub -----------------------
    def qpsolvers_form(self, Px: np.ndarray, q: np.ndarray, Ax: np.ndarray, lo: np.ndarray, up: np.ndarray) -> tuple:
        A = self.A_matrix(Ax).tocsr()
        eq = self.kinds == "eq"
        box = self.kinds == "box"
        gen = self.kinds == "lower"
        lb = np.full(self.nx, -INF)
        ub = np.full(self.nx, INF)
        bv = self.box_var[box]
        lb[bv] = lo[box]
        ub[bv] = up[box]
        G = -A[np.flatnonzero(gen)] if gen.any() else None
        h = -lo[gen] if gen.any() else None
        return self.P_matrix(Px), q, G, h, A[np.flatnonzero(eq)], lo[eq], lb, ub


def layout_for(problem: AllocationProblem, conic: bool = False) -> Layout:
    """The layout of the problem's structure (one per structure and process: a layout is a pure function of
    it, read-only once built)."""
    crit = problem.criterion
    smooth = has_energy(crit.name) and crit.delta > 0
    contact, polygon = (), 0
    if problem.contact is not None:
        contact, polygon = problem.contact.signature
        if not conic and not polygon:
            raise ValueError("friction circles on a QP layout need a polygon (AllocationProblem.contact.polygon)")
    return _layout(problem.m, crit.name, smooth, bool(conic and is_barrier(crit.name)), contact, polygon)


@functools.lru_cache(maxsize=256)
def _layout(m: int, name: str, smooth: bool, conic: bool, contact: tuple = (), polygon: int = 0) -> Layout:
    return Layout(m, name, smooth, conic, contact, polygon)


def non_finite(Px: np.ndarray, q: np.ndarray, Ax: np.ndarray, lo: np.ndarray, up: np.ndarray) -> str:
    """What is not finite in a QP's data (the matrices and the linear cost anywhere, the bounds where NaN or
    where an infinite bound faces the wrong way), or "": every backend checks this before its solver's call,
    so that no solver sees such data (qpsolvers' SCS raised ValueError("ScsWork allocation error!") on a
    barrier model's infinite curvature: issue 26)."""
    for label, a in (("P", Px), ("q", q), ("A", Ax)):
        if not np.isfinite(a).all():
            return f"non-finite entries in the solver's {label} data"
    if np.isnan(lo).any() or np.isnan(up).any() or (lo == np.inf).any() or (up == -np.inf).any():
        return "non-finite entries in the solver's bounds"
    return ""


def check_convex(problem: AllocationProblem, backend: str) -> Solution | None:
    """Solution(status="failed") for a criterion a convex backend cannot take, else None."""
    crit = problem.criterion
    if not crit.convex:
        return Solution(None, "failed", message=f"backend {backend!r} cannot solve {crit.name!r}: it is "
                        "non-convex (a local method only); use gpm or newton")
    return None


def wrench_scale(problem: AllocationProblem) -> float:
    return 1.0 + problem.wrench_magnitude


def classify_failure(problem: AllocationProblem, backend: str, message: str) -> Solution:
    """After a solver did not return an optimum: "infeasible" when no tau in the limits meets the wrench
    (or, for barrier criteria, none strictly inside them), else "failed" with the solver's message."""
    _, unalloc = closest_wrench(problem.C, problem.wrench, problem.lower, problem.upper, contact=problem.contact)
    if np.max(np.abs(unalloc)) > 1e-7 * wrench_scale(problem):
        return Solution(None, "infeasible", message=message)
    if is_barrier(problem.criterion.name):
        _, margin = strictly_feasible_point(problem.C, problem.wrench, problem.lower, problem.upper)
        if margin <= 1e-9:
            return Solution(None, "infeasible", message=message)
    return Solution(None, "failed", message=f"{backend}: {message}")


def accept(problem: AllocationProblem, tau: ArrayLike | None, backend: str, message: str = "",
           iterations: int | None = None, info: dict | None = None) -> Solution:
    """Solution for a solver's claimed optimum, falling back to classify_failure when tau misses the
    wrench (solvers at loose tolerances on near-infeasible problems) or leaves the open box (barrier).

    Torques within the limits carry the residual r = F - C^T tau and max |r| computed here (Solution.checked):
    the shared post-processing (postprocess.finish) starts its polish from them instead of computing them again."""
    if tau is None:
        return classify_failure(problem, backend, message or "no solution")
    tau = np.asarray(tau, dtype=float)
    r = problem.wrench - problem.C.T @ tau
    resid = max_abs(r)  # (NaN when tau holds a NaN or an inf)
    if not resid <= 1e-5 * wrench_scale(problem):  # also catches NaN and inf in tau
        return classify_failure(problem, backend, f"solution misses the wrench by {resid:.3g}")
    lo, up = problem.lower, problem.upper
    # how far tau is beyond its limits (> 0 outside, <= 0 inside): one reduction on the control-step path
    beyond = np.maximum(lo - tau, tau - up).max()
    if problem.criterion.barrier:
        if not beyond < 0.0:
            return classify_failure(problem, backend, "solution on the boundary of the limits")
    elif beyond > 0.0 and beyond > 1e-6 * (1.0 + problem.widest_limit):  # (widest_limit only when outside)
        return classify_failure(problem, backend, "solution outside the limits")
    if problem.contact is not None and gauge(tau, problem.contact).max() > 1.0 + 1e-6:
        return classify_failure(problem, backend, "solution outside the friction circles")
    checked = (tau, r, resid) if beyond <= 0.0 else None
    return Solution(tau, "optimal", iterations, message, info or {}, checked=checked)
