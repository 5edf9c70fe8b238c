"""Stability and gain analysis of the controller-observer scheme, as ``fleet check`` reports it.

What is computed, with the paper's equation numbers:

* the observer matrix Ltilde = -(L (x) I_Nn + Pi*) of eq. (12), (22) and its spectrum
  (Appendix E: Hurwitz exactly when the graph is strongly connected);
* the spectral radius of the forward-Euler observer error map I + T k_o Ltilde, i.e. eq. (8)
  sampled at T with an exact input estimate;
* the spectral radius of the whole sampled closed loop of the unsaturated scheme
  (eq. 8 by forward Euler, eq. 18-21, plant x_{k+1} = x_k + T u_k) with a zero reference;
* the sufficient gain conditions: eq. (32) (unsaturated, Theorem 1) and eq. (44)
  (saturated, Theorem 2) with P_o from the Lyapunov equation (30), Q_o = I, and the
  switching-topology variant of section 6 (P_o = I/2, Q_o = L_S (x) I + Pi*);
* the Jacobian norms nu_2(N) and nu_2'(N) of eq. (57), (58).

Decoupling (Appendix E). Ltilde = -sum_m (L + V_m) (x) Pi_m with V_m = e_m e_m^T and
Pi_m = V_m (x) I_n. Ordering the stacked estimate error x~* (robot i's estimate of
coordinate d of robot m) by (m, d) first and the observer i last turns Ltilde into the
block diagonal of -(L + V_m), m = 1..N, each block repeated n times. Eigenvalues, the
Lyapunov equation (30) with Q_o = I and the section-6 matrix Q_o therefore split into N
problems of size N x N, and no N^2 n matrix is ever formed except by
:func:`observer_matrix_dense` (for tests). Blocks whose index m are exchanged by a graph
automorphism (a rotation or the reflection of robot indices, as in the ring, reverse
ring, complete and line presets) are similar, so only one block per orbit is solved.

All functions are pure; Laplacians are (N, N) arrays as returned by
``runtime.topology.Graph.laplacian()`` (row i holds robot i's in-neighbours).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from scipy.linalg import lapack
from scipy.sparse.csgraph import connected_components

from robots.formation import KINDS as LAWS
from robots.types import ControlLaw, Gains
from runtime.topology import Graph

# Relative tolerance for "spectral radius < 1" and "max real part < 0" verdicts.
_TOL = 1e-12


# --------------------------------------------------------------------------- results


@dataclass(frozen=True, eq=False)
class ObserverSpectrum:
    """Eigenvalues of Ltilde (eq. 12, 22), gathered block by block.

    eigenvalues:   (N, N) complex; row m holds the eigenvalues of -(L + V_m), each of
                   which is an eigenvalue of Ltilde of multiplicity n (times repeats).
    max_real:      largest real part over all of Ltilde's eigenvalues [dimensionless;
                   multiply by k_o for 1/s].
    hurwitz:       every eigenvalue has a negative real part; decided exactly from the
                   graph (every L + V_m is nonsingular iff the graph is strongly
                   connected, Appendix E), not from the rounded eigenvalues.
    slowest_block: the m whose block attains ``max_real``.
    """

    eigenvalues: np.ndarray
    max_real: float
    hurwitz: bool
    slowest_block: int


@dataclass(frozen=True)
class GainCondition:
    """A sufficient condition on the observer gain k_o (eq. 32 or eq. 44).

    required_ko: the bound; the condition is ``given_ko > required_ko`` [1/s].
    given_ko:    the observer gain in use [1/s].
    lambda_PM:   largest eigenvalue of P_o (eq. 28).
    lambda_Qm:   smallest eigenvalue of Q_o (eq. 31).
    k_c:         sqrt(N) k_1c + k_2c (eq. 26) [1/s].
    satisfied:   given_ko > required_ko.
    equation:    "32" (unsaturated law) or "44" (saturated and scaled laws).
    basis:       which Lyapunov function gave lambda_PM and lambda_Qm.
    worst_index: for the switching condition, the index (in the list given) of the
                 Laplacian with the smallest lambda_Qm; None otherwise.
    required_ko_symmetric: eq. 44 only (None for eq. 32): the bound from the symmetric
                 form of eq. (43). The quadratic form of V' has the cross terms
                 -rho_1c z1 z2 - rho_2c z1 z3, whose symmetric matrix has -rho_2c/2 in
                 both (1, 3) and (3, 1); the paper's eq. (43) prints -rho_1c/2 in (1, 3),
                 and eq. (44) is the determinant of that non-symmetric matrix. The
                 symmetric matrix is positive definite iff
                 k_o lambda_Qm - 4 N^2 lambda_PM k_c > rho_1c^2/(4 k_1c) + rho_2c^2/(4 k_2c)
                 (Schur complement), stricter than eq. (44) whenever rho_2c > rho_1c.
    """

    required_ko: float
    given_ko: float
    lambda_PM: float
    lambda_Qm: float
    k_c: float
    satisfied: bool
    equation: str
    basis: str = ""
    worst_index: int | None = None
    required_ko_symmetric: float | None = None

    @property
    def satisfied_symmetric(self) -> bool | None:
        """given_ko > required_ko_symmetric; None for eq. 32."""
        if self.required_ko_symmetric is None:
            return None
        return bool(self.given_ko > self.required_ko_symmetric)


@dataclass(frozen=True)
class GraphReport:
    """What ``fleet check`` says about one topology of the schedule.

    index, name:         position in the schedule and the graph's name.
    start, end:          the interval [start, end) in which the graph is in force [s].
    robots:              N.
    strongly_connected, balanced: Appendix B properties.
    unreached:           robots that robot 0's information never reaches.
    max_real:            largest real part of Ltilde's eigenvalues (< 0 iff Hurwitz).
    observer_radius:     spectral radius of I + T k_o Ltilde.
    closed_loop_radius:  spectral radius of the sampled unsaturated closed loop (for the
                         saturated and scaled laws: of its linearisation at zero error);
                         None when N exceeds the size limit.
    condition:           the gain condition that applies, None when none does (the
                         graph is not strongly connected).
    switching:           the schedule switches between different graphs, so section 6
                         applies (needs balanced graphs).
    sample_time:         T [s].
    law:                 the control law kind.
    """

    index: int
    name: str
    start: float
    end: float
    robots: int
    strongly_connected: bool
    balanced: bool
    unreached: tuple[int, ...]
    max_real: float
    observer_radius: float
    closed_loop_radius: float | None
    condition: GainCondition | None
    switching: bool
    sample_time: float
    law: str


# ------------------------------------------------------------------ Jacobian norms


def nu2(N: int) -> float:
    """||J_2|| = sigma_max(J_2) = sqrt(2 - 2 cos((N-1) pi / N)) <= 2 (eq. 57). Needs N >= 2."""
    _check_pair_count(N)
    return float(np.sqrt(2.0 - 2.0 * np.cos((N - 1) * np.pi / N)))


def nu2_prime(N: int) -> float:
    """||J_2^+|| = 1 / sigma_min(J_2) = 1 / sqrt(2 - 2 cos(pi / N)) (eq. 58). Needs N >= 2."""
    _check_pair_count(N)
    return float(1.0 / np.sqrt(2.0 - 2.0 * np.cos(np.pi / N)))


def _check_pair_count(N: int) -> None:
    if isinstance(N, bool) or not isinstance(N, int | np.integer) or N < 2:
        raise ValueError(f"J_2 needs N >= 2 robots, got {N!r}")


# ---------------------------------------------------------------- observer matrix


def observer_matrix_dense(L: np.ndarray, n: int) -> np.ndarray:
    """Ltilde = -(L (x) I_Nn + Pi*) of eq. (12), (22), as a dense matrix.

    L: (N, N) Laplacian; n: dimension of each robot's state.
    Returns (N^2 n, N^2 n), acting on x~* = [x - 1xh; ...; x - Nxh] (eq. 10).
    Memory grows as N^4 n^2: for tests and small N only.
    """
    L = _laplacian(L)
    n = _dimension(n)
    N = L.shape[0]
    # Pi* = diag(Pi_1, ..., Pi_N) selects, in robot i's estimate, robot i's own coordinates.
    own = (np.arange(N)[:, None] == np.arange(N)[None, :]).astype(float)
    pi_star = np.diag(np.repeat(own.ravel(), n))
    return -(np.kron(L, np.eye(N * n)) + pi_star)


def observer_spectrum(L: np.ndarray) -> ObserverSpectrum:
    """Eigenvalues of Ltilde from the N blocks -(L + V_m) (Appendix E).

    L: (N, N) Laplacian. The result does not depend on n (each eigenvalue is repeated n
    times in Ltilde) nor on k_o (the observer error matrix is k_o Ltilde).
    """
    L = _laplacian(L)
    rows, _ = _block_data(L, lyapunov=False)
    return _spectrum_from_rows(L, rows)


def observer_discrete_radius(L: np.ndarray, k_o: float, T: float, *,
                             spectrum: ObserverSpectrum | None = None) -> float:
    """Spectral radius of the forward-Euler observer error map I + T k_o Ltilde.

    L: (N, N) Laplacian; k_o: observer gain [1/s]; T: sample time [s].
    spectrum: a precomputed ``observer_spectrum(L)`` to reuse.

    This is eq. (8) sampled at T when every robot's input estimate is exact: below 1
    the estimation error contracts at every tick, at or above 1 it does not decay (or
    grows). It equals max over m of rho(I - T k_o (L + V_m)).
    """
    L = _laplacian(L)
    k_o = _positive(k_o, "k_o")
    T = _positive(T, "T")
    if spectrum is None:
        spectrum = observer_spectrum(L)
    return float(np.max(np.abs(1.0 + T * k_o * spectrum.eigenvalues)))


def observer_lyapunov_blocks(L: np.ndarray) -> np.ndarray:
    """P_m solving A_m^T P_m + P_m A_m = -I_N with A_m = -(L + V_m), for every m.

    L: (N, N) Laplacian of a strongly connected graph.
    Returns (N, N, N): ``P[m]``. The solution of eq. (30) with Q_o = I is
    P_o = sum_m P_m (x) Pi_m, i.e. the same block diagonal in the order of the module
    docstring. Solved with ``scipy.linalg.solve_continuous_lyapunov``; the gain
    conditions use a faster route that gives the same eigenvalues.
    """
    L = _laplacian(L)
    N = L.shape[0]
    if not _strongly_connected(L):
        raise ValueError("eq. (30) has no positive definite solution: the graph is not strongly connected")
    eye = np.eye(N)
    out = np.empty((N, N, N))
    for m in range(N):
        a_m = -(L + np.diag(eye[m]))
        # scipy solves a X + X a^H = q, so pass a = A_m^T for A_m^T P + P A_m = -I.
        out[m] = scipy.linalg.solve_continuous_lyapunov(a_m.T, -eye)
    return out


# ---------------------------------------------------------------- gain conditions


def lyapunov_condition(L: np.ndarray, gains: Gains, n: int, law: str | ControlLaw) -> GainCondition:
    """The sufficient gain condition of Theorem 1 (eq. 32) or Theorem 2 (eq. 44), fixed graph.

    L: (N, N) Laplacian of a strongly connected graph; gains: k_o, k_1c, k_2c [1/s];
    n: dimension of each robot's state; law: "unsaturated" (eq. 32) or "saturated" /
    "scaled" (eq. 44; the scaled law of eq. 46 has the same stability properties).

    P_o solves eq. (30) with Q_o = I, so lambda_Qm = 1 and lambda_PM = max over m of
    the largest eigenvalue of P_m (:func:`observer_lyapunov_blocks`). Neither depends
    on n, because every block of Ltilde is repeated n times.

    Unsaturated, eq. (32):  k_o > 4 N^2 lambda_PM k_c / lambda_Qm, k_c = sqrt(N) k_1c + k_2c.
    Saturated, eq. (44):    k_o > (4 N^2 lambda_PM k_c + rho_1c^2 / (4 k_1c)
                                   + rho_1c rho_2c / (4 k_2c)) / lambda_Qm,
    rho_1c = sqrt(N) k_1c + nu_2 nu_2' k_2c and rho_2c = N nu_2 rho_1c (eq. 40, 42).
    Both are conservative sufficient conditions: gains that miss them may still work.
    """
    L = _laplacian(L)
    _dimension(n)
    kind = _law_kind(law)
    _check_gains(gains)
    if not _strongly_connected(L):
        raise ValueError("Theorems 1 and 2 need a strongly connected graph (Ltilde is singular)")
    _, lam_pm = _block_data(L, lyapunov=True)
    return _fixed_condition(L.shape[0], gains, kind, lam_pm)


def _fixed_condition(N: int, gains: Gains, kind: str, lam_pm: float) -> GainCondition:
    return _condition(N, gains, kind, lam_pm, 1.0, "P_o from eq. (30) with Q_o = I", None)


def switching_condition(Ls: Sequence[np.ndarray], gains: Gains, n: int,
                        law: str | ControlLaw) -> GainCondition:
    """The gain condition of section 6 for switching among balanced strongly connected graphs.

    Ls: Laplacians (N, N) of every graph the schedule visits; gains, n, law as in
    :func:`lyapunov_condition`.

    With V_o = x~*^T x~* / 2 (eq. 45), i.e. P_o = I/2, and x~*' = k_o Ltilde x~* + p
    (eq. 22), V_o' = -k_o x~*^T Q_o x~* + x~*^T p with Q_o = L_S (x) I_Nn + Pi*,
    L_S = (L + L^T)/2, which is positive definite for a balanced strongly connected
    graph (L_S is then the Laplacian of the connected mirror graph). With
    ||p|| <= 2 N^2 k_c ||x~*|| (eq. 26) this is eq. (31) with lambda_PM = 1/2, so the
    required gain is eq. (32) or (44) with lambda_PM = 1/2:

        unsaturated:  k_o > 2 N^2 k_c / lambda_Qm,
        saturated:    k_o > (2 N^2 k_c + rho_1c^2/(4 k_1c) + rho_1c rho_2c/(4 k_2c)) / lambda_Qm,

    with lambda_Qm the smallest eigenvalue of Q_o, minimised over the graphs (the worst
    case). Q_o = sum_m (L_S + V_m) (x) Pi_m, so lambda_Qm = min_m lambda_min(L_S + V_m).
    V_o is a common Lyapunov function, so the bound holds for any switching signal.
    """
    if len(Ls) == 0:
        raise ValueError("switching_condition needs at least one Laplacian")
    _dimension(n)
    kind = _law_kind(law)
    _check_gains(gains)
    mats = [_laplacian(L) for L in Ls]
    N = mats[0].shape[0]
    worst, lam_qm = 0, np.inf
    for k, L in enumerate(mats):
        if L.shape[0] != N:
            raise ValueError(f"Laplacian {k} is {L.shape[0]}x{L.shape[0]}, expected {N}x{N}")
        if not _balanced(L):
            raise ValueError(f"Laplacian {k}: section 6 needs balanced graphs (in-degree = out-degree)")
        if not _strongly_connected(L):
            raise ValueError(f"Laplacian {k}: section 6 needs strongly connected graphs")
        ls = 0.5 * (L + L.T)
        lam = min(_sym_min_eig(ls + _unit(N, m)) for m in _orbit_representatives(ls))
        if lam < lam_qm:
            worst, lam_qm = k, lam
    return _condition(N, gains, kind, 0.5, float(lam_qm),
                      "section 6: P_o = I/2, Q_o = L_S (x) I + Pi*", worst)


def _condition(N: int, gains: Gains, kind: str, lam_pm: float, lam_qm: float,
               basis: str, worst: int | None) -> GainCondition:
    k1, k2, ko = float(gains.centroid), float(gains.formation), float(gains.observer)
    k_c = np.sqrt(N) * k1 + k2
    bound = 4.0 * N**2 * lam_pm * k_c
    symmetric = None
    if kind == "unsaturated":
        equation = "32"
    else:
        equation = "44"
        # With one robot there is no formation task: J_2 is empty and its terms vanish.
        coupling = nu2(N) * nu2_prime(N) if N >= 2 else 0.0
        rho1 = np.sqrt(N) * k1 + coupling * k2
        rho2 = N * (nu2(N) if N >= 2 else 0.0) * rho1
        # Eq. (44) as printed (the determinant of the non-symmetric eq. 43), and the
        # positive definiteness of eq. (43)'s symmetric form (see GainCondition).
        symmetric = float((bound + rho1**2 / (4.0 * k1) + rho2**2 / (4.0 * k2)) / lam_qm)
        bound += rho1**2 / (4.0 * k1) + rho1 * rho2 / (4.0 * k2)
    required = float(bound / lam_qm)
    return GainCondition(required_ko=required, given_ko=ko, lambda_PM=float(lam_pm),
                         lambda_Qm=float(lam_qm), k_c=float(k_c), satisfied=bool(ko > required),
                         equation=equation, basis=basis, worst_index=worst,
                         required_ko_symmetric=symmetric)


# ------------------------------------------------------------------- closed loop


def closed_loop_matrix(L: np.ndarray, gains: Gains, T: float) -> np.ndarray:
    """One tick of the sampled unsaturated scheme with zero reference, for one axis (n = 1).

    L: (N, N) Laplacian; gains [1/s]; T: sample time [s].
    Returns M: (N + N^2, N + N^2) with z_{k+1} = M z_k, z = (x, 1xh, ..., Nxh).

    Per tick, with every robot using the values of tick k (synchronous):
        u_i      = -(k_1c J_1 + k_2c J_2,i^+ J_2) ixh                   (eq. 18-20)
        ixh_{k+1} = ixh + T (k_o (sum_{j in N_i} (jxh - ixh) + Pi_i (x - ixh)) + iu^)
                   with iu^ = -(1_N k_1c J_1 + k_2c J_2^+ J_2) ixh          (eq. 8, 21)
        x_{k+1}   = x + T u.
    Every term acts per coordinate (all matrices are (.) (x) I_n), so the n-dimensional
    loop is n copies of this one.
    """
    L = _laplacian(L)
    _check_gains(gains)
    T = _positive(T, "T")
    N = L.shape[0]
    G = _input_gain(N, gains)
    ko = float(gains.observer)
    size = N + N * N
    M = np.zeros((size, size))
    M[:N, :N] = np.eye(N)
    eye = np.eye(N)
    for i in range(N):
        block = slice(N + i * N, N + (i + 1) * N)
        M[i, block] = -T * G[i]
        M[block, :N] = T * ko * np.diag(eye[i])
    M[N:, N:] = (np.eye(N * N)
                 - T * ko * np.kron(L, eye)
                 - T * ko * np.diag((np.arange(N)[:, None] == np.arange(N)[None, :]).ravel().astype(float))
                 - T * np.kron(eye, G))
    return M


def closed_loop_radius(L: np.ndarray, gains: Gains, T: float, max_n: int = 40) -> float | None:
    """Spectral radius of :func:`closed_loop_matrix`; None when N > max_n.

    Below 1 the sampled unsaturated loop (and, locally, the saturated and scaled ones,
    whose linearisation at zero error is the same) converges; the cost is a dense
    eigenvalue problem of size N + N^2 (a few seconds at N = 40 with a single BLAS
    thread; oversubscribed multi-threaded BLAS makes it several times slower).
    """
    L = _laplacian(L)
    if L.shape[0] > max_n:
        return None
    return float(np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(L, gains, T)))))


def _input_gain(N: int, gains: Gains) -> np.ndarray:
    """(N, N) G with u_j(ixh) = -G[j] ixh for a zero reference (eq. 21), one axis."""
    k1, k2 = float(gains.centroid), float(gains.formation)
    G = np.full((N, N), k1 / N)
    if N >= 2:
        J2 = np.zeros((N - 1, N))
        J2[np.arange(N - 1), np.arange(N - 1)] = -1.0
        J2[np.arange(N - 1), np.arange(1, N)] = 1.0
        G = G + k2 * (np.linalg.pinv(J2) @ J2)
    return G


# ----------------------------------------------------------------- schedule report


def analyse_schedule(graphs_with_intervals: Sequence[tuple[float, float, Graph]], gains: Gains,
                     T: float, n: int, law: str | ControlLaw, *,
                     max_n: int = 40) -> list[GraphReport]:
    """Analyse every topology of a schedule (``Schedule.intervals(end)``).

    Per graph: strong connectivity and balance, Ltilde's largest real part, the sampled
    observer's spectral radius, the sampled closed loop's spectral radius (N <= max_n)
    and the gain condition that applies: eq. (30)-based eq. (32)/(44) for a fixed
    graph; for a schedule that switches between different graphs, section 6's condition
    for each balanced graph (the worst case over the schedule is the largest
    ``required_ko``), and the fixed-graph condition, valid only while the graph stays in
    force, for unbalanced ones. No condition applies to a graph that is not strongly
    connected.
    """
    kind = _law_kind(law)
    _check_gains(gains)
    T = _positive(T, "T")
    _dimension(n)
    switching = len({g.edges for _, _, g in graphs_with_intervals}) > 1
    reports = []
    for index, (start, end, graph) in enumerate(graphs_with_intervals):
        L = graph.laplacian()
        balanced = graph.balanced()
        fixed = _strongly_connected(L) and not (switching and balanced)
        # One decomposition per block serves both the spectrum and eq. (30).
        rows, lam_pm = _block_data(L, lyapunov=fixed)
        spectrum = _spectrum_from_rows(L, rows)
        sc = spectrum.hurwitz
        condition: GainCondition | None = None
        if sc and fixed:
            condition = _fixed_condition(graph.n, gains, kind, lam_pm)
        elif sc:
            condition = switching_condition([L], gains, n, kind)
        reports.append(GraphReport(
            index=index, name=graph.name, start=float(start), end=float(end), robots=graph.n,
            strongly_connected=sc, balanced=balanced, unreached=tuple(graph.unreached()),
            max_real=spectrum.max_real,
            observer_radius=observer_discrete_radius(L, gains.observer, T, spectrum=spectrum),
            closed_loop_radius=closed_loop_radius(L, gains, T, max_n=max_n),
            condition=condition, switching=switching, sample_time=T, law=kind))
    return reports


def _symmetric_note(c: GainCondition) -> str:
    """Eq. 44's bound from the symmetric form of eq. 43, for the report line ('' for eq. 32)."""
    if c.required_ko_symmetric is None:
        return ""
    return (f" (eq. 43 symmetric form: k_o > {c.required_ko_symmetric:.4g}, "
            + ("satisfied)" if c.satisfied_symmetric else "not met)"))


def format_report(reports: Sequence[GraphReport]) -> list[str]:
    """One line per topology (and a closing line for switching schedules), for the CLI."""
    lines = []
    for r in reports:
        label = f"topology[{r.index}]"
        if r.name and r.name != label:
            label += f" {r.name}"
        parts = [f"{label} [{r.start:g}, {r.end:g}) s: "]
        if r.strongly_connected:
            parts.append("strongly connected, " + ("balanced" if r.balanced else "not balanced"))
        else:
            missing = ", ".join(str(k) for k in r.unreached)
            parts.append("NOT strongly connected"
                         + (f" (robot 0 never reaches robots {missing})" if missing else "")
                         + "; Ltilde is singular, the estimates cannot converge")
        parts.append(f"; observer at T={r.sample_time:g} s: spectral radius "
                     f"{_radius(r.observer_radius)} ({_verdict(r.observer_radius)})")
        if r.closed_loop_radius is not None:
            what = "closed loop" if r.law == "unsaturated" else "closed loop linearised at zero error"
            parts.append(f"; {what}: spectral radius {_radius(r.closed_loop_radius)} "
                         f"({_verdict(r.closed_loop_radius)})")
        else:
            parts.append(f"; closed loop not computed for N = {r.robots} (dense N + N^2 problem)")
        c = r.condition
        if c is not None:
            where = " (section 6)" if c.worst_index is not None else ""
            parts.append(f"; eq. {c.equation}{where} requires k_o > {c.required_ko:.4g} "
                         f"(given {c.given_ko:g}): "
                         + ("satisfied" if c.satisfied else "conservative sufficient condition not met"))
            parts.append(_symmetric_note(c))
            if r.switching and c.worst_index is None:
                parts.append("; not balanced, so no guarantee across switches (section 6)")
        lines.append("".join(parts))
    if reports and reports[0].switching:
        covered = [(r.condition, r.index) for r in reports
                   if r.condition is not None and r.condition.worst_index is not None]
        if len(covered) == len(reports):
            c, worst = max(covered, key=lambda item: item[0].required_ko)
            lines.append(f"switching: V_o = x~'x~/2 is a common Lyapunov function (section 6); "
                         f"worst case topology[{worst}] requires k_o > {c.required_ko:.4g} "
                         f"(given {c.given_ko:g}): "
                         + ("satisfied" if c.satisfied else "conservative sufficient condition not met")
                         + _symmetric_note(c))
        else:
            lines.append("switching: section 6 needs every topology balanced and strongly connected; "
                         "the convergence proof does not cover this schedule")
    return lines


def _radius(radius: float) -> str:
    """Three significant digits, or as many as it takes not to print a radius below 1 as 1."""
    for digits in range(3, 13):
        text = f"{radius:.{digits}g}"
        if float(text) != 1.0 or abs(radius - 1.0) <= _TOL:
            return text
    return text


def _verdict(radius: float) -> str:
    if radius < 1.0 - _TOL:
        return "stable"
    if radius <= 1.0 + _TOL:
        return "not asymptotically stable"
    return "unstable"


# ------------------------------------------------------------------ block helpers


def _block_data(L: np.ndarray, *, lyapunov: bool) -> tuple[np.ndarray, float]:
    """Per block A_m = -(L + V_m): its eigenvalues and, if asked, max_m lambda_max(P_m).

    Returns rows (N, N) complex (row m = eigenvalues of A_m) and lambda_PM, the largest
    eigenvalue of the solution of eq. (30) with Q_o = I (NaN unless ``lyapunov``).
    """
    N = L.shape[0]
    rows = np.empty((N, N), dtype=complex)
    lam_pm = -np.inf
    symmetric = np.array_equal(L, L.T)
    for rep, members in _orbits(L).items():
        b = L + _unit(N, rep)
        if symmetric:
            ev = np.linalg.eigvalsh(b)
            rows[members] = -ev
            if lyapunov:
                # Symmetric A_m: P_m = (L + V_m)^{-1} / 2.
                lam_pm = max(lam_pm, 0.5 / ev[0])
        elif lyapunov:
            # Bartels-Stewart with one real Schur form A_m^T = U S U^T: S Y + Y S^T = -I
            # with Y = U^T P_m U, which has P_m's eigenvalues, so U is never formed.
            s, _sdim, wr, wi, _vs, _work, info = lapack.dgees(
                _no_sort, -b.T, compute_v=0, sort_t=0)
            if info != 0:
                raise np.linalg.LinAlgError(f"real Schur form of block {rep} failed (dgees info {info})")
            rows[members] = wr + 1j * wi
            y, scale, info = lapack.dtrsyl(s, s, -np.eye(N), trana="N", tranb="T", isgn=1)
            if info < 0:
                raise np.linalg.LinAlgError(f"Lyapunov block {rep} failed (dtrsyl info {info})")
            y = y / scale
            lam_pm = max(lam_pm, float(np.linalg.eigvalsh(0.5 * (y + y.T))[-1]))
        else:
            rows[members] = -np.linalg.eigvals(b)
    return rows, (float(lam_pm) if lyapunov else float("nan"))


def _no_sort(re: float, im: float) -> None:
    return None


def _spectrum_from_rows(L: np.ndarray, rows: np.ndarray) -> ObserverSpectrum:
    per_block = rows.real.max(axis=1)
    m = int(np.argmax(per_block))
    max_real = float(per_block[m])
    hurwitz = _strongly_connected(L) and max_real < 0.0
    return ObserverSpectrum(eigenvalues=rows, max_real=max_real, hurwitz=bool(hurwitz),
                            slowest_block=m)


def _sym_min_eig(b: np.ndarray) -> float:
    return float(np.linalg.eigvalsh(b)[0])


def _unit(N: int, m: int) -> np.ndarray:
    v = np.zeros((N, N))
    v[m, m] = 1.0
    return v


def _orbit_representatives(L: np.ndarray) -> list[int]:
    return list(_orbits(L))


def _orbits(L: np.ndarray) -> dict[int, list[int]]:
    """Robots grouped by the automorphisms found among the index rotation and reflection.

    If p is an automorphism (L[p][:, p] == L) and Q the permutation with Q[i, p_i] = 1,
    then Q (L + V_m) Q^T = L + V_{p^-1(m)}: blocks in one orbit are similar and have the
    same eigenvalues and the same Lyapunov eigenvalues.
    """
    N = L.shape[0]
    parent = list(range(N))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    idx = np.arange(N)
    for p in ((idx + 1) % N, N - 1 - idx):
        if np.array_equal(L[np.ix_(p, p)], L):
            for m in range(N):
                ra, rb = find(m), find(int(p[m]))
                if ra != rb:
                    parent[max(ra, rb)] = min(ra, rb)
    groups: dict[int, list[int]] = {}
    for m in range(N):
        groups.setdefault(find(m), []).append(m)
    return groups


def _strongly_connected(L: np.ndarray) -> bool:
    if L.shape[0] <= 1:
        return True
    count, _ = connected_components(L != 0, directed=True, connection="strong")
    return bool(count == 1)


def _balanced(L: np.ndarray) -> bool:
    # Rows of a Laplacian sum to zero; columns do too exactly when in- and out-degrees agree.
    return bool(np.allclose(L.sum(axis=0), 0.0, atol=1e-12))


# -------------------------------------------------------------------- validation


def _laplacian(L: np.ndarray) -> np.ndarray:
    a = np.asarray(L, dtype=float)
    if a.ndim != 2 or a.shape[0] != a.shape[1] or a.shape[0] == 0:
        raise ValueError(f"a Laplacian must be a non-empty square matrix, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("the Laplacian has non-finite entries")
    if not np.allclose(a.sum(axis=1), 0.0, atol=1e-9):
        raise ValueError("the rows of a Laplacian must sum to zero (section 2)")
    return a


def _dimension(n: int) -> int:
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"the state dimension n must be an integer >= 1, got {n!r}")
    return int(n)


def _positive(value: float, name: str) -> float:
    v = float(value)
    if not np.isfinite(v) or v <= 0.0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return v


def _check_gains(gains: Gains) -> None:
    _positive(gains.observer, "gains.observer (k_o)")
    _positive(gains.centroid, "gains.centroid (k_1c)")
    _positive(gains.formation, "gains.formation (k_2c)")


def _law_kind(law: str | ControlLaw) -> str:
    kind = law.kind if isinstance(law, ControlLaw) else law
    if kind not in LAWS:
        raise ValueError(f"unknown control law {kind!r}; expected one of {', '.join(LAWS)}")
    return kind
