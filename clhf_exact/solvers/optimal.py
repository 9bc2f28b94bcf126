"""Exact optima of the E-CMDP (Definition 4) and the C-CMDP (Definition 3) as occupancy-measure LPs.

E-CMDP: over the Markov occupancy d_h(s, a) = P^π(S_h = s, A_h = a), shape ``(H, S, A)``,

    max Σ d_h(s, a) r̄(s, a)   s.t.  Σ_a d_1(s, a) = P_1(s),
                                   Σ_a d_{h+1}(s', a) = Σ_{s, a} d_h(s, a) P(s' | s, a),
                                   Σ d_h(s, a) c̄_n(s, a) ≤ 0 for every n,   d ≥ 0,

with r̄(s, a) = E[r(s, a, S')] and c̄_n likewise; π_h(a | s) = d_h(s, a) / Σ_b d_h(s, b) is optimal among
all history-dependent policies (Markov policies suffice for expected constraints).

C-CMDP (with the thresholds θ_n of Algorithm 1): the same LP over the nodes x = (s, C_h) of the
cost-augmented layered MDP (:mod:`clhf_exact.engine.augmented`, collapsed by default), one block x_h of shape
``(n_h, A)`` per layer h = 0..H-1, flows through ``transitions[h]`` and the single constraint

    P(ν(T) > 0) = Σ_{x, a} x_{H-1}(x, a) P(final node violated | x, a) ≤ δ.

Because C_h is part of the state, a Markov policy π_h(a | s, C_h) on the augmented MDP is optimal among
all history-dependent policies of the original MDP; the LP's normalised solution is such a policy. Nodes
whose outcome no policy can change are solved in closed form (reward-optimal continuation) and left out
of the LP (:class:`ChanceLP`), which is what keeps the paper's FrozenLake LP at ~60k variables.

Both LPs are assembled as one sparse matrix (``scipy.sparse.bmat`` of the per-layer blocks) and solved
through cvxpy (Clarabel or HiGHS), or with ``scipy.optimize.linprog(method="highs")`` (``"SCIPY"``). The
C-CMDP has the exact Lagrangian-dual path ``solver="DUAL"`` (:mod:`clhf_exact.solvers.lagrangian`), its default: exact
up to float round-off and ~60× faster than Clarabel on the binding FrozenLake, where every LP backend returns
a policy whose exact violation exceeds δ by 1e-8 to 1e-7 (their feasibility tolerances). On large problems whose
cumulative costs fill a small integer box (:func:`clhf_exact.engine.lattice.lattice_for`) the dual path and the smallest
violation stream layer by layer on the dense cost lattice (:mod:`clhf_exact.solvers.lattice_dual`) instead: no layered MDP
is built, and the policy returned is a :class:`~clhf_exact.engine.lattice_policy.LatticePolicy`.

Every returned policy is re-evaluated by the exact engine (:mod:`clhf_exact.engine.evaluation`); a result is
``"optimal"`` only if that re-evaluation satisfies the constraint up to the engine's round-off
(:data:`~clhf_exact._validation.ROUND_OFF`), never on the solver's word alone (see
:class:`ConstrainedResult` for the statuses). Before an LP is built its size is estimated
(:func:`lp_memory_estimate`) and checked against the memory budget (:mod:`clhf_exact.budget`), so a problem too
large for the solver is refused in seconds instead of aborting the process.

Longer than 600 lines because every solver path (the E-CMDP and C-CMDP LPs on three backends, the dual path,
backward induction) ends in the same memory estimate, exact re-evaluation and status rule, which live here once.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, cast

import numpy as np
import scipy.sparse as sp

from clhf_exact._progress import Stages
from clhf_exact._validation import ROUND_OFF, check_choice, check_delta, check_mdp, read_only_float_array
from clhf_exact.budget import MemoryBudget, check_within_budget
from clhf_exact.budget import memory_budget as memory_budget_bytes
from clhf_exact.costs import Costs, CostsLike, ThresholdsLike, as_costs
from clhf_exact.engine.augmented import LayeredMDP, build_layered_mdp, layered_mdp
from clhf_exact.engine.evaluation import expected_costs, expected_return, layered_outcomes, violation_probability
from clhf_exact.engine.lattice import ENGINES, lattice_for_engine
from clhf_exact.engine.lattice_policy import policy_outcomes
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import AugmentedPolicy, MarkovPolicy
from clhf_exact.results import PolicyResult
from clhf_exact.solvers.lagrangian import infeasible_message, safest_policy, solve_dual

#: Solvers of the occupancy LPs: cvxpy with Clarabel or HiGHS, or scipy's HiGHS directly.
LP_SOLVERS = ("CLARABEL", "HIGHS", "SCIPY")
#: Clarabel settings used unless ``solver_options`` overrides them. QDLDL factorises the layered flow KKT
#: systems about twice as fast as the multithreaded faer default on 2 cores (FrozenLake). Clarabel's default
#: tolerances (1e-8) leave the LP's optimum ~1.5e-6 off on FrozenLake (flow residuals times values up to H);
#: 3e-9 brings it to ~3e-7 for ~10% more iterations, while 1e-9 stalls on degenerate instances.
CLARABEL_DEFAULTS = {"direct_solve_method": "qdldl", "tol_feas": 3e-9, "tol_gap_abs": 3e-9, "tol_gap_rel": 3e-9}
#: The Lagrangian-dual path of :mod:`clhf_exact.solvers.lagrangian` (C-CMDP and smallest violation only).
DUAL = "DUAL"
#: Statuses of a :class:`ConstrainedResult` (see there).
OPTIMAL, OPTIMAL_INACCURATE, OPTIMAL_VIOLATING = "optimal", "optimal_inaccurate", "optimal_violating"
#: Bytes a solver takes per entry of its problem (nonzeros of the constraint matrix plus variables plus
#: constraints), for :func:`lp_memory_estimate`. Measured by peak RSS on FrozenLake (H = 50, 100): cvxpy's
#: canonicalisation copies the matrices several times and Clarabel's LDLᵀ factorisation of the KKT system adds
#: fill-in (~450 B per entry at H = 100, growing with size); HiGHS through cvxpy is similar, scipy's linprog
#: skips cvxpy. The factors round those measurements up; fill-in can still exceed them on other sparsity patterns.
SOLVER_BYTES_PER_ENTRY = {"CLARABEL": 600, "HIGHS": 600, "SCIPY": 400}


@dataclasses.dataclass(frozen=True, eq=False, kw_only=True, repr=False)
class ConstrainedResult(PolicyResult):
    """The optimum of a constrained (or unconstrained) MDP problem, with an exact re-evaluation.

    A :class:`~clhf_exact.results.PolicyResult`; its fields, with what they mean here:

    Attributes:
        problem: ``"C-CMDP"`` (Definition 3), ``"E-CMDP"`` (Definition 4) or ``"unconstrained"``.
        status: ``"optimal"`` — the solver reports an optimum and the exact re-evaluation of ``policy``
            satisfies the constraint (C-CMDP: P^π(ν(T) > 0) ≤ δ + :data:`~clhf_exact._validation.ROUND_OFF`, the engine's
            round-off, not the solver's 1e-8; E-CMDP: max_n v_{c_n} ≤ :data:`~clhf_exact._validation.ROUND_OFF` ·
            max(1, H·max|c|)); ``"optimal_inaccurate"`` — the same, but cvxpy reports reduced accuracy;
            ``"optimal_violating"`` — the solver reports an optimum but the exact re-evaluation violates the
            constraint by more than that tolerance (``message`` gives the excess; use ``solver="DUAL"``).
        solver_status: the solver's own status (cvxpy's, scipy's, or ``"optimal"`` for the dual path).
        message: a one-line human-readable summary (with the excess if the policy violates).
        value: the return v_r^π(P_1) of ``policy``, re-evaluated exactly by the engine.
        lp_value: the solver's own optimal value (LP objective, D(λ*) for the dual path, the
            backward-induction value for the unconstrained problem).
        optimum: the exact optimum of the problem, i.e. ``value`` (the result is the optimum it is compared
            with); ``relative_gap`` is 0.
        policy: the optimal policy: :class:`AugmentedPolicy` π_h(a | s, C_h) for the C-CMDP (a
            :class:`~clhf_exact.engine.lattice_policy.LatticePolicy` when the dual path streamed on the cost lattice),
            :class:`MarkovPolicy` ``(H, S, A)`` otherwise.
        violation_probability: P^π(ν(T) > 0) of ``policy`` under the problem's costs and thresholds,
            re-evaluated exactly (NaN when no costs were given).
        lp_violation_probability: the solver's own value of it (NaN if the solver does not compute it).
        expected_costs: v^π_{c_n,1}(P_1) of ``policy``, ``(N,)``, re-evaluated exactly.
        lp_expected_costs: the solver's own values, ``(N,)`` (NaN where not computed).
        delta: δ for the C-CMDP, None otherwise.
        multiplier: the optimal Lagrange multiplier: λ* of the chance constraint (a float) for the C-CMDP, the
            ``(N,)`` read-only array of the N expected-cost constraints' multipliers for the E-CMDP, NaN
            unconstrained.
        constraint_gap: the exact slack of the constraint at ``policy``: δ − P^π(ν(T) > 0) for the
            C-CMDP, −max_n v_{c_n} for the E-CMDP (NaN unconstrained); negative means violated by that much.
        discrepancy: the largest absolute difference between the exact re-evaluation (value, violation,
            expected costs) and the solver's own numbers: the solver's tolerance (LPs: ~1e-9 on small
            problems, ~5e-7 on FrozenLake with Clarabel; the dual path: round-off).
        solver: ``"CLARABEL"``, ``"HIGHS"``, ``"SCIPY"``, ``"DUAL"`` or ``"BACKWARD_INDUCTION"``.
        build_time: seconds to obtain the (cached) layered MDP and assemble the problem.
        solve_time: wall-clock seconds of the solve (for cvxpy including its canonicalisation).
        solver_time: seconds reported by the solver itself (NaN if it reports none).
        wall_time: ``build_time + solve_time``.
        n_variables, n_constraints: size of the LP (for the dual path: of the LP it replaces).
        iterations: solver iterations (batched backward sweeps for the dual path), None if unknown.
        history: empty (the solvers record no iterates).
    """

    problem: str
    solver_status: str
    lp_value: float
    lp_violation_probability: float
    expected_costs: np.ndarray
    lp_expected_costs: np.ndarray
    constraint_gap: float
    discrepancy: float
    solver: str
    build_time: float
    solve_time: float
    solver_time: float
    n_variables: int
    n_constraints: int
    iterations: int | None

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("expected_costs", "lp_expected_costs"):
            object.__setattr__(self, name, read_only_float_array(getattr(self, name)))

    def _summary(self) -> list[str]:
        return [f"solver={self.solver}"]


@dataclasses.dataclass(frozen=True, eq=False)
class _LinearProgram:
    """max objective·x s.t. equality·x = rhs, inequality·x ≤ bound, x ≥ 0 (all sparse, one vector x)."""

    objective: np.ndarray
    equality: sp.csr_matrix
    rhs: np.ndarray
    inequality: sp.csr_matrix
    bound: np.ndarray

    @property
    def n_variables(self) -> int:
        return int(self.objective.shape[0])

    @property
    def n_constraints(self) -> int:
        return int(self.equality.shape[0] + self.inequality.shape[0])


@dataclasses.dataclass(frozen=True)
class _Solution:
    status: str
    x: np.ndarray | None
    multipliers: np.ndarray | None
    solve_time: float
    solver_time: float
    iterations: int | None


def _check_solver(solver, allowed: tuple[str, ...]) -> str:
    name = solver.upper() if isinstance(solver, str) else solver
    if name not in allowed:
        raise ValueError(f"solver: expected one of {', '.join(map(repr, allowed))}, got {solver!r}")
    return name


def lp_memory_estimate(n_variables: int, n_constraints: int, n_nonzeros: int, solver: str) -> int:
    """Bytes ``solver`` is expected to take for an LP of this size: :data:`SOLVER_BYTES_PER_ENTRY` times
    (nonzeros of the constraint matrix + variables + constraints), the nonnegativity rows included."""
    return int(SOLVER_BYTES_PER_ENTRY[solver] * (n_nonzeros + 2 * n_variables + n_constraints))


def _check_lp_memory(
    what: str, n_variables: int, n_constraints: int, n_nonzeros: int, solver: str, budget: int, advice: str
) -> None:
    """Refuse, before anything is allocated for it, an LP whose solver would exceed the memory budget."""
    check_within_budget(
        f"the {what} LP for {solver} ({n_variables:,} variables, {n_constraints:,} constraints, {n_nonzeros:,} "
        f"nonzeros; {SOLVER_BYTES_PER_ENTRY[solver]} bytes per entry for the solver and its factorisation)",
        lp_memory_estimate(n_variables, n_constraints, n_nonzeros, solver),
        budget,
        advice=advice,
    )


def _solve_lp(lp: _LinearProgram, solver: str, options: dict | None, *, what: str, advice: str) -> _Solution:
    """Solve ``lp`` with cvxpy (``"CLARABEL"``, ``"HIGHS"``) or scipy's linprog (``"SCIPY"``).

    A failure inside the solver (cvxpy's ``SolverError``, a ``ValueError`` from linprog's options) raises
    :class:`RuntimeError` naming the solver, ``what`` was solved and ``advice``.
    """
    options = dict(options or {})
    if lp.n_variables == 0:
        # Every node is decided: the constraints are constants (sums of probabilities, so round-off only).
        feasible = bool(np.all(lp.bound >= -1e-9) and np.all(np.abs(lp.rhs) <= 1e-9))
        return _Solution(
            "optimal" if feasible else "infeasible",
            np.zeros(0) if feasible else None,
            np.zeros(lp.inequality.shape[0]),
            0.0,
            0.0,
            0,
        )
    if solver == "SCIPY":
        from scipy.optimize import linprog

        has_inequality = lp.inequality.shape[0] > 0
        start = time.perf_counter()
        try:
            # scipy-stubs type A_ub and A_eq as dense arrays and options as a TypedDict of literal keys; the
            # HiGHS methods take sparse matrices, and the options are the caller's.
            result = linprog(  # type: ignore[call-overload]
                -lp.objective,
                A_ub=lp.inequality if has_inequality else None,
                b_ub=lp.bound if has_inequality else None,
                A_eq=lp.equality,
                b_eq=lp.rhs,
                bounds=(0, None),
                method="highs",
                options=options or None,
            )
        except (ValueError, TypeError) as error:
            raise RuntimeError(f"solver: SCIPY (linprog, HiGHS) failed on the {what} LP: {error}; {advice}") from error
        elapsed = time.perf_counter() - start
        status = {0: "optimal", 2: "infeasible", 3: "unbounded"}.get(result.status, f"scipy status {result.status}")
        if result.status != 0:
            return _Solution(status, None, None, elapsed, float("nan"), None)
        multipliers = -np.asarray(result.ineqlin.marginals) if has_inequality else np.zeros(0)
        return _Solution(status, np.asarray(result.x), multipliers, elapsed, elapsed, int(result.nit))

    import cvxpy as cp

    if solver == "CLARABEL":
        for name, value in CLARABEL_DEFAULTS.items():
            options.setdefault(name, value)

    x = cp.Variable(lp.n_variables, nonneg=True)
    constraints = [lp.equality @ x == lp.rhs]
    if lp.inequality.shape[0] > 0:
        constraints.append(lp.inequality @ x <= lp.bound)
    problem = cp.Problem(cp.Maximize(lp.objective @ x), constraints)
    start = time.perf_counter()
    try:
        problem.solve(solver=solver, **options)
    except cp.error.SolverError as error:
        raise RuntimeError(
            f"solver: {solver} (through cvxpy) failed on the {what} LP ({lp.n_variables:,} variables): {error}; "
            f"{advice}"
        ) from error
    elapsed = time.perf_counter() - start
    status = str(problem.status)
    if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        return _Solution(status, None, None, elapsed, float("nan"), None)
    stats = problem.solver_stats
    solver_time = float(stats.solve_time) if stats is not None and stats.solve_time is not None else float("nan")
    iterations = int(stats.num_iters) if stats is not None and stats.num_iters is not None else None
    multipliers = (
        np.atleast_1d(np.asarray(constraints[1].dual_value, dtype=np.float64)) if len(constraints) > 1 else np.zeros(0)
    )
    return _Solution(status, np.asarray(x.value, dtype=np.float64), multipliers, elapsed, solver_time, iterations)


def _normalise(flow: np.ndarray) -> np.ndarray:
    """π(a | x) = flow(x, a) / Σ_b flow(x, b) on rows ``(n, A)`` with mass, uniform on the others."""
    flow = np.clip(flow, 0.0, None)
    mass = flow.sum(axis=-1, keepdims=True)
    uniform = np.full_like(flow, 1.0 / flow.shape[-1])
    return np.where(mass > 0, flow / np.where(mass > 0, mass, 1.0), uniform)


def _per_pair_costs(mdp: FiniteMDP, costs: Costs) -> np.ndarray:
    """c̄_n(s, a) = E[c_n(s, a, S')], ``(N, S, A)``."""
    return np.einsum("sat,nsat->nsa", mdp.transition, costs.values)


# ----------------------------------------------------------------------------------------------------------
# The C-CMDP on the cost-augmented layered MDP


@dataclasses.dataclass(frozen=True, eq=False)
class ChanceLP:
    """The C-CMDP occupancy LP on a layered MDP, over its *open* nodes only.

    A node is open if some policy can still change its outcome: both a violating and a safe final node are
    reachable from it (exact boolean reachability backwards through ``transitions``). Every other node is
    decided, whether collapsed as such by :mod:`clhf_exact.engine.augmented` (cost bounds) or not: its violation
    no action can change, so an optimal policy plays the reward-optimal Markov policy π* there (backward
    induction on the MDP) and collects V*_h(s). The LP therefore has variables x_h(x, a) ≥ 0 only for the
    open nodes x of layers h = 0..H-1; flow into a decided node leaves the LP with the value V*_h(s), its
    violation (0 or 1) and the expected costs of π* from there. Open nodes only come from open nodes.

    Attributes:
        layered: the layered MDP.
        undecided: one int64 array per layer h = 0..H-1 of its open node indices (U_h).
        offsets: int64 ``(H + 1,)``; x_h ``(|U_h|, A)`` is ``x[offsets[h]:offsets[h+1]]`` flattened
            row-major (index ``offsets[h] + k·A + a`` for the k-th open node).
        objective: ``(n,)``, r̄(s, a) plus the expected V* of the decided successors.
        equality: CSR ``(Σ_h |U_h|, n)`` and ``rhs``: Σ_a x_0(x, a) = P(X_0 = x) and, for h ≥ 1,
            Σ_a x_h(x', a) − Σ_{x, a} x_{h-1}(x, a) P(x' | x, a) = 0 (blocks on and below the diagonal).
        violation: ``(n,)``, probability of stepping into a decided node that violates.
        costs: ``(N, n)``, c̄_n(s, a) plus the expected future costs under π* of the decided successors.
        constant_value, constant_violation, constant_costs ``(N,)``: contributions of the decided nodes of
            layer 0.
        continuation: int64 ``(H, S)``, the actions of π* played on decided nodes.
    """

    layered: LayeredMDP
    undecided: tuple
    offsets: np.ndarray
    objective: np.ndarray
    equality: sp.csr_matrix
    rhs: np.ndarray
    violation: np.ndarray
    costs: np.ndarray
    constant_value: float
    constant_violation: float
    constant_costs: np.ndarray
    continuation: np.ndarray

    @property
    def n_variables(self) -> int:
        return int(self.objective.shape[0])

    def linear_program(self, delta: float) -> _LinearProgram:
        """The LP max objective·x s.t. flows, violation·x ≤ δ − constant_violation, x ≥ 0."""
        return _LinearProgram(
            self.objective,
            self.equality,
            self.rhs,
            sp.csr_matrix(self.violation[None, :]),
            np.array([delta - self.constant_violation]),
        )

    def policy(self, x: np.ndarray) -> AugmentedPolicy:
        """π_h(a | x) ∝ x_h(x, a) on open nodes (uniform where x has no mass), π* on decided ones."""
        n_actions = self.layered.mdp.n_actions
        eye = np.eye(n_actions)
        tables = []
        for h, nodes in enumerate(self.undecided):
            table = eye[self.continuation[h][self.layered.layers[h].states]]
            table[nodes] = _normalise(x[self.offsets[h] : self.offsets[h + 1]].reshape(-1, n_actions))
            tables.append(table)
        return AugmentedPolicy(self.layered, tuple(tables))


def chance_lp(layered: LayeredMDP) -> ChanceLP:
    """Assemble the C-CMDP occupancy LP of ``layered`` (see :class:`ChanceLP`), vectorised per layer."""
    mdp, costs = layered.mdp, layered.costs
    n_actions, horizon = mdp.n_actions, layered.horizon
    values, continuation = _reward_optimal(mdp)
    future_costs = _future_costs(mdp, continuation, costs)
    per_pair = _per_pair_costs(mdp, costs)
    can_violate, can_be_safe = _reachable_outcomes(layered)
    undecided = [np.flatnonzero(can_violate[h] & can_be_safe[h]) for h in range(horizon)] + [np.zeros(0, np.int64)]

    def exits(h: int) -> np.ndarray:
        """Per node of layer h: (V*, violated, future costs) if decided, zeros if open; ``(n_h, 2 + N)``."""
        layer = layered.layers[h]
        decided = ~(can_violate[h] & can_be_safe[h])[:, None]
        columns = np.column_stack([values[h][layer.states], ~can_be_safe[h], future_costs[h][:, layer.states].T])
        return np.where(decided, columns, 0.0)

    sizes = [len(nodes) for nodes in undecided[:horizon]]
    objective, violation, pair_costs, diagonal, inflow = [], [], [], [], []
    for h in range(horizon):
        pairs = (undecided[h][:, None] * n_actions + np.arange(n_actions)).ravel()
        step = layered.transitions[h][pairs]
        leaving = step @ exits(h + 1)
        states = layered.layers[h].states[undecided[h]]
        objective.append(mdp.expected_reward[states].ravel() + leaving[:, 0])
        violation.append(leaving[:, 1])
        pair_costs.append(per_pair[:, states].reshape(costs.n_constraints, -1) + leaving[:, 2:].T)
        diagonal.append(sp.kron(sp.identity(sizes[h], format="csr"), np.ones((1, n_actions)), format="csr"))
        inflow.append(step[:, undecided[h + 1]].T.tocsr())
    # Open nodes only come from open nodes, so the non-empty layers are a prefix 0..depth-1.
    depth = int(np.count_nonzero(sizes))
    blocks: list[list[sp.csr_matrix | None]] = [[None] * depth for _ in range(depth)]
    for h in range(depth):
        blocks[h][h] = diagonal[h]
        if h > 0:
            blocks[h][h - 1] = -inflow[h - 1]
    # bmat with format="csr" returns a csr_matrix; the stubs say spmatrix.
    equality = cast(sp.csr_matrix, sp.bmat(blocks, format="csr")) if depth else sp.csr_matrix((0, 0))
    initial = np.asarray(layered.initial, dtype=np.float64)
    rhs = np.concatenate([initial[undecided[0]], np.zeros(sum(sizes[1:]))])
    start = initial @ exits(0)
    for array in undecided:
        array.setflags(write=False)
    return ChanceLP(
        layered,
        tuple(undecided[:horizon]),
        np.concatenate([[0], np.cumsum(np.asarray(sizes) * n_actions)]),
        np.concatenate(objective),
        equality,
        rhs,
        np.concatenate(violation),
        np.concatenate(pair_costs, axis=1),
        float(start[0]),
        float(start[1]),
        start[2:],
        continuation,
    )


def _reachable_outcomes(layered: LayeredMDP) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per layer h = 0..H, boolean ``(n_h,)``: can some policy reach a violating / a safe final node?

    Exact: sums of positive transition probabilities are positive.
    """
    n_actions = layered.mdp.n_actions
    # Filled from the last layer back.
    can_violate: list[Any] = [None] * (layered.horizon + 1)
    can_be_safe: list[Any] = [None] * (layered.horizon + 1)
    can_violate[-1], can_be_safe[-1] = layered.violated, ~layered.violated
    for h in range(layered.horizon - 1, -1, -1):
        # Bit 0: can violate, bit 1: can be safe; OR-ed over each node's entries (its A rows are consecutive, and
        # every row has an entry, so the node ranges start strictly increasing as reduceat needs).
        matrix = layered.transitions[h]
        codes = can_violate[h + 1].astype(np.uint8) | (can_be_safe[h + 1].astype(np.uint8) << 1)
        reach = np.bitwise_or.reduceat(codes[matrix.indices], matrix.indptr[:-1:n_actions])
        can_violate[h], can_be_safe[h] = (reach & 1).astype(bool), (reach & 2).astype(bool)
    return can_violate, can_be_safe


def _reward_optimal(mdp: FiniteMDP) -> tuple[np.ndarray, np.ndarray]:
    """Backward induction on the MDP: V*_h(s) ``(H+1, S)`` (V*_H = 0) and the first maximising actions ``(H, S)``."""
    values = np.zeros((mdp.horizon + 1, mdp.n_states))
    actions = np.empty((mdp.horizon, mdp.n_states), dtype=np.int64)
    for h in range(mdp.horizon - 1, -1, -1):
        q_values = mdp.expected_reward + mdp.transition @ values[h + 1]
        actions[h] = np.argmax(q_values, axis=1)
        values[h] = q_values.max(axis=1)
    return values, actions


def _future_costs(mdp: FiniteMDP, actions: np.ndarray, costs: Costs) -> np.ndarray:
    """E[Σ_{t ≥ h} c_n | S_h = s] under the deterministic Markov policy ``actions`` ``(H, S)``; ``(H+1, N, S)``."""
    per_pair = _per_pair_costs(mdp, costs)
    states = np.arange(mdp.n_states)
    future = np.zeros((mdp.horizon + 1, costs.n_constraints, mdp.n_states))
    for h in range(mdp.horizon - 1, -1, -1):
        chosen = mdp.transition[states, actions[h]]
        future[h] = per_pair[:, states, actions[h]] + future[h + 1] @ chosen.T
    return future


def _evaluate(mdp: FiniteMDP, policy, costs: Costs | None) -> tuple[float, float, np.ndarray]:
    value = expected_return(mdp, policy)
    if costs is None:
        return value, float("nan"), np.zeros(0)
    return value, violation_probability(mdp, policy, costs), np.asarray(expected_costs(mdp, policy, costs))


def _discrepancy(*pairs) -> float:
    """max |engine − solver| over the (engine, solver) pairs the solver reports (finite solver numbers)."""
    gaps = [
        np.max(np.abs(np.atleast_1d(engine) - np.atleast_1d(solver)))
        for engine, solver in pairs
        if np.size(engine) and np.all(np.isfinite(solver))
    ]
    return float(max(gaps)) if gaps else 0.0


def _open_lp_size(layered: LayeredMDP) -> tuple[int, int, int]:
    """(variables, constraints, nonzeros) of :func:`chance_lp` ``(layered)``, counted without building it.

    Nonzeros are bounded by the successors of the open (node, action) pairs plus two per variable (the action
    sums and the violation row).
    """
    can_violate, can_be_safe = _reachable_outcomes(layered)
    n_actions = layered.mdp.n_actions
    n_variables = n_nonzeros = 0
    for h in range(layered.horizon):
        nodes = np.flatnonzero(can_violate[h] & can_be_safe[h])
        rows = (nodes[:, None] * n_actions + np.arange(n_actions)).ravel()
        indptr = layered.transitions[h].indptr
        n_variables += len(rows)
        n_nonzeros += int(np.sum(indptr[rows + 1] - indptr[rows]))
    n_open = n_variables // n_actions
    return n_variables, n_open + 1, n_nonzeros + 2 * n_variables


def solve_chance_constrained(
    mdp: FiniteMDP,
    costs: CostsLike,
    delta: float,
    thresholds: ThresholdsLike | None = None,
    solver: str = DUAL,
    *,
    collapse: bool = True,
    solver_options: dict | None = None,
    memory_budget: MemoryBudget = None,
    progress: bool = False,
    engine: str = "auto",
) -> ConstrainedResult:
    """The C-CMDP optimum max_π v_r^π s.t. P^π(ν(T) > 0) ≤ δ over all history-dependent policies.

    Definition 3 with the thresholds θ_n of Algorithm 1: ν(τ) = max_n Σ_h c_n(s_h, a_h, s_{h+1}) − θ_n, and
    ν = 0 is safe.

    Args:
        mdp: the MDP.
        costs: :class:`Costs` or an ``(N, S, A, S)`` array.
        delta: δ ∈ [0, 1] (Definition 3 asks (0, 1); the closed ends are meaningful here).
        thresholds: θ ``(N,)``, overriding those of ``costs``.
        solver: ``"DUAL"`` (default: the exact Lagrangian-dual path, :func:`clhf_exact.solvers.lagrangian.solve_dual`),
            or an occupancy-LP backend: ``"CLARABEL"``, ``"HIGHS"`` (both through cvxpy), ``"SCIPY"`` (linprog
            with HiGHS). The LP backends stop at their feasibility tolerance (~1e-8), so their policy may
            violate δ by that much; the result then has status ``"optimal_violating"``.
        collapse: build the layered MDP with decided nodes collapsed (same optimum, fewer variables).
        solver_options: keyword arguments for ``cvxpy.Problem.solve`` or ``linprog``'s ``options``.
        memory_budget: bytes (int, or a string like ``"2GB"``) the layered MDP and the LP solver may take;
            default :func:`clhf_exact.budget.memory_budget`.
        progress: show a bar of the stages (structure, solve, exact re-evaluation); an LP on the binding
            FrozenLake takes ~20 s.
        engine: where the DUAL path runs: ``"auto"`` (default: on the dense cost lattice from
            :data:`~clhf_exact.engine.lattice.SOLVER_MIN_ENTRIES` entries when it fits the budget, else on the layered
            MDP), ``"lattice"`` (the policy is then a :class:`~clhf_exact.engine.lattice_policy.LatticePolicy`; a box
            past :data:`~clhf_exact.engine.lattice.MAX_BOX` or the budget is refused) or ``"layered"`` (an
            :class:`AugmentedPolicy`). The same exact optimum either way; the LP backends and ``collapse=False`` run
            on the layered MDP only.

    Returns:
        A :class:`ConstrainedResult` whose policy is an :class:`AugmentedPolicy` π_h(a | s, C_h); its status is
        ``"optimal"`` only if the exact re-evaluation satisfies P^π(ν(T) > 0) ≤ δ + 1e-12.

    Raises:
        ValueError: for δ outside [0, 1], an unknown solver, a δ below the smallest achievable violation
            probability (the message states it), or an LP whose estimated solver memory
            (:func:`lp_memory_estimate`) exceeds the budget (the message states both; use ``solver="DUAL"``).
        RuntimeError: if an LP solver fails (the message names it and suggests ``solver="DUAL"``).
    """
    delta = check_delta(delta, low_open=False, high_open=False)
    solver = _check_solver(solver, LP_SOLVERS + (DUAL,))
    engine = _check_solver_engine(engine, solver, collapse)
    costs = as_costs(costs, thresholds, mdp)
    budget = memory_budget_bytes(memory_budget)
    stages = ["cost-augmented structure", "dual path" if solver == DUAL else f"LP ({solver})", "exact re-evaluation"]
    with Stages(stages, progress, "C-CMDP") as bar:
        return _solve_chance(mdp, costs, delta, solver, collapse, solver_options, budget, bar, engine)


def _check_solver_engine(engine: object, solver: str, collapse: bool = True) -> str:
    engine = check_choice("engine", engine, ENGINES)
    if engine == "lattice" and (solver != DUAL or not collapse):
        raise ValueError(
            f"engine: 'lattice' runs the DUAL path only, with collapse=True; got solver={solver!r}, "
            f"collapse={collapse!r} (use engine='auto' or 'layered')"
        )
    return engine


def _solve_chance(
    mdp: FiniteMDP,
    costs: Costs,
    delta: float,
    solver: str,
    collapse: bool,
    solver_options: dict | None,
    budget: int,
    bar: Stages,
    engine: str = "auto",
) -> ConstrainedResult:
    start = time.perf_counter()
    if solver == DUAL and collapse:
        lattice = lattice_for_engine(mdp, costs, budget, engine, solver=True)
        if lattice is not None:
            bar.next()
            return _chance_on_lattice(lattice, delta, start, bar)
    layered = (
        layered_mdp(mdp, costs, memory_budget=budget)
        if collapse
        else build_layered_mdp(mdp, costs, collapse=False, memory_budget=budget)
    )
    n_variables, n_constraints, n_nonzeros = _open_lp_size(layered)

    if solver == DUAL:
        build_time = time.perf_counter() - start
        bar.next()
        start = time.perf_counter()
        dual = solve_dual(layered, delta)
        solve_time = time.perf_counter() - start
        bar.next()
        # The exact re-evaluation of the returned policy: one forward pass for its return, violation and costs.
        value, violation, cost_values = layered_outcomes(layered, dual.policy)
        if dual.weight > 0:
            low_costs = layered_outcomes(layered, dual.low.policy())[2]
            high_costs = layered_outcomes(layered, dual.high.policy())[2]
            lp_costs = (1.0 - dual.weight) * low_costs + dual.weight * high_costs
        else:
            lp_costs = cost_values  # the policy is ``low`` itself
        return _dual_result(
            dual, (value, violation, cost_values), lp_costs, delta, build_time, solve_time, n_variables, n_constraints
        )

    advice = "use solver='DUAL' (exact, no LP)"
    _check_lp_memory("C-CMDP", n_variables, n_constraints, n_nonzeros, solver, budget, advice)
    smallest = safest_policy(layered).violation_probability
    if smallest > delta + ROUND_OFF:
        raise ValueError(infeasible_message(delta, smallest))
    problem = chance_lp(layered)
    build_time = time.perf_counter() - start
    bar.next()
    solution = _solve_lp(problem.linear_program(delta), solver, solver_options, what="C-CMDP", advice=advice)
    bar.next()
    if solution.x is None:
        if solution.status.startswith("infeasible"):
            raise ValueError(
                f"delta: solver {solver} reports the C-CMDP LP {solution.status!r} for delta = {delta!r}, which is "
                f"within solver tolerance of the smallest achievable violation probability {smallest:.12g} "
                "(exact backward induction); use solver='DUAL' (exact) or a slightly larger delta"
            )
        raise RuntimeError(f"solver: {solver} failed on the C-CMDP LP with status {solution.status!r}; {advice}")
    policy = problem.policy(solution.x)
    value, violation, cost_values = _evaluate(mdp, policy, costs)
    return _chance_result(
        status=solution.status,
        value=value,
        lp_value=float(problem.objective @ solution.x + problem.constant_value),
        policy=policy,
        violation=violation,
        lp_violation=float(problem.violation @ solution.x + problem.constant_violation),
        cost_values=cost_values,
        lp_costs=problem.costs @ solution.x + problem.constant_costs,
        delta=delta,
        multipliers=solution.multipliers,
        solver=solver,
        build_time=build_time,
        solve_time=solution.solve_time,
        solver_time=solution.solver_time,
        n_variables=problem.n_variables,
        n_constraints=problem.equality.shape[0] + 1,
        iterations=solution.iterations,
    )


def _chance_on_lattice(lattice, delta: float, start: float, bar: Stages) -> ConstrainedResult:
    """The DUAL path streamed on the dense cost lattice (:mod:`clhf_exact.solvers.lattice_dual`): no layered MDP is built,
    the policy is a :class:`~clhf_exact.engine.lattice_policy.LatticePolicy`, and the LP it replaces is counted as one variable
    per (lattice node, action) and one flow constraint per lattice node."""
    from clhf_exact.solvers import lattice_dual

    build_time = time.perf_counter() - start
    start = time.perf_counter()
    dual = lattice_dual.solve_dual(lattice, delta)
    solve_time = time.perf_counter() - start
    bar.next()
    value, violation, cost_values = policy_outcomes(lattice, dual.policy)
    lp_costs = dual.policy.mixed_costs if dual.weight > 0 else cost_values
    n_nodes = lattice.n_entries + lattice.mdp.n_states * (lattice.horizon + 1)
    return _dual_result(
        dual,
        (value, violation, cost_values),
        lp_costs,
        delta,
        build_time,
        solve_time,
        n_nodes * lattice.mdp.n_actions,
        n_nodes,
    )


def _dual_result(
    dual, outcomes, lp_costs, delta, build_time, solve_time, n_variables, n_constraints
) -> ConstrainedResult:
    """The result of the DUAL path (on the layered MDP or the lattice): ``outcomes`` is the exact re-evaluation
    (return, violation, expected costs) of ``dual.policy``; the dual's own numbers stand where an LP's would."""
    value, violation, cost_values = outcomes
    return _chance_result(
        status=OPTIMAL,
        value=value,
        lp_value=dual.dual_value,
        policy=dual.policy,
        violation=violation,
        lp_violation=dual.violation_probability,
        cost_values=cost_values,
        lp_costs=lp_costs,
        delta=delta,
        multipliers=np.array([dual.lam]),
        solver=DUAL,
        build_time=build_time,
        solve_time=solve_time,
        solver_time=solve_time,
        n_variables=n_variables,
        n_constraints=n_constraints,
        iterations=dual.iterations,
    )


def _verdict(solver_status: str, excess: float, tolerance: float, what: str, solver: str) -> tuple[str, str]:
    """(status, note): ``"optimal_violating"`` with the excess if the exact re-evaluation exceeds ``tolerance``."""
    if excess > tolerance:
        advice = (
            "use solver='DUAL' (exact)"
            if what == "delta"
            else "tighten the solver's tolerances (solver_options) or another LP backend"
        )
        return OPTIMAL_VIOLATING, (
            f"; the exact re-evaluation VIOLATES the constraint: {what} exceeded by {excess:.3e} (more than the "
            f"engine's round-off {tolerance:.0e}) although {solver} reports {solver_status!r}; {advice}"
        )
    return (OPTIMAL if solver_status == OPTIMAL else OPTIMAL_INACCURATE), ""


def _chance_result(
    *,
    status,
    value,
    lp_value,
    policy,
    violation,
    lp_violation,
    cost_values,
    lp_costs,
    delta,
    multipliers,
    solver,
    build_time,
    solve_time,
    solver_time,
    n_variables,
    n_constraints,
    iterations,
) -> ConstrainedResult:
    discrepancy = _discrepancy((value, lp_value), (violation, lp_violation), (cost_values, lp_costs))
    gap = delta - violation
    verdict, note = _verdict(status, -gap, ROUND_OFF, "delta", solver)
    multiplier = float(np.asarray(multipliers)[0])
    message = (
        f"C-CMDP {verdict} ({solver}): return {value:.10g}, violation probability {violation:.12g} "
        f"(delta = {delta:g}, multiplier {multiplier:.6g}); exact re-evaluation differs from the "
        f"solver's numbers by {discrepancy:.2e}{note}"
    )
    return ConstrainedResult(
        problem="C-CMDP",
        status=verdict,
        solver_status=status,
        message=message,
        value=value,
        lp_value=lp_value,
        optimum=value,
        relative_gap=0.0,
        policy=policy,
        violation_probability=violation,
        lp_violation_probability=lp_violation,
        expected_costs=cost_values,
        lp_expected_costs=lp_costs,
        delta=delta,
        multiplier=multiplier,
        constraint_gap=gap,
        discrepancy=discrepancy,
        solver=solver,
        build_time=build_time,
        solve_time=solve_time,
        solver_time=solver_time,
        wall_time=build_time + solve_time,
        n_variables=n_variables,
        n_constraints=n_constraints,
        iterations=iterations,
    )


def min_violation_probability(
    mdp: FiniteMDP,
    costs: CostsLike,
    thresholds: ThresholdsLike | None = None,
    *,
    solver: str = DUAL,
    solver_options: dict | None = None,
    memory_budget: MemoryBudget = None,
    engine: str = "auto",
) -> float:
    """min_π P^π(ν(T) > 0) over all history-dependent policies: the smallest δ for which the C-CMDP is feasible.

    Args:
        mdp, costs, thresholds: as in :func:`solve_chance_constrained`.
        solver: ``"DUAL"`` (default: backward induction on the layered MDP minimising the violation, the λ → ∞
            end of the dual path, :func:`clhf_exact.solvers.lagrangian.safest_policy`; exact up to float round-off,
            and the value the infeasibility errors quote) or ``"CLARABEL"``, ``"HIGHS"``, ``"SCIPY"`` (the
            occupancy LP with the violation as objective, to solver tolerance; ~500× slower on FrozenLake).
        solver_options, memory_budget, engine: as in :func:`solve_chance_constrained`.
    """
    solver = _check_solver(solver, LP_SOLVERS + (DUAL,))
    engine = _check_solver_engine(engine, solver)
    budget = memory_budget_bytes(memory_budget)
    costs = as_costs(costs, thresholds, mdp)
    if solver == DUAL:
        lattice = lattice_for_engine(mdp, costs, budget, engine, solver=True)
        if lattice is not None:
            from clhf_exact.solvers.lattice_dual import safest_policy as safest_on_lattice

            return safest_on_lattice(lattice).violation_probability
    layered = layered_mdp(mdp, costs, memory_budget=budget)
    if solver == DUAL:
        return safest_policy(layered).violation_probability
    advice = "use solver='DUAL' (exact, no LP)"
    _check_lp_memory("smallest-violation", *_open_lp_size(layered), solver, budget, advice)
    problem = chance_lp(layered)
    lp = _LinearProgram(
        -problem.violation, problem.equality, problem.rhs, sp.csr_matrix((0, problem.n_variables)), np.zeros(0)
    )
    solution = _solve_lp(lp, solver, solver_options, what="smallest-violation", advice=advice)
    if solution.x is None:
        raise RuntimeError(
            f"solver: {solver} failed on the smallest-violation LP with status {solution.status!r}; {advice}"
        )
    return float(np.clip(problem.violation @ solution.x + problem.constant_violation, 0.0, 1.0))


# ----------------------------------------------------------------------------------------------------------
# The E-CMDP and the unconstrained problem on the plain MDP


def expected_lp_matrices(mdp: FiniteMDP, costs: Costs) -> dict:
    """The sparse pieces of the E-CMDP occupancy LP over d ``(H, S, A)``, flattened row-major.

    Returns a dict with ``objective`` ``(H·S·A,)``, ``equality`` CSR ``(H·S, H·S·A)`` with ``rhs`` (flow
    conservation, one row per (h, s)), and ``costs`` ``(N, H·S·A)`` (c̄_n at each (h, s, a)).
    """
    n_states, n_actions, horizon = mdp.n_states, mdp.n_actions, mdp.horizon
    action_sum = sp.kron(sp.identity(n_states, format="csr"), np.ones((1, n_actions)), format="csr")
    inflow = sp.csr_matrix(mdp.transition.reshape(n_states * n_actions, n_states).T)
    equality = (
        sp.kron(sp.identity(horizon, format="csr"), action_sum, format="csr")
        - sp.kron(sp.eye(horizon, k=-1, format="csr"), inflow, format="csr")
    ).tocsr()
    rhs = np.concatenate([mdp.initial, np.zeros((horizon - 1) * n_states)])
    objective = np.tile(mdp.expected_reward.ravel(), horizon)
    per_pair = _per_pair_costs(mdp, costs).reshape(costs.n_constraints, -1)
    return {"objective": objective, "equality": equality, "rhs": rhs, "costs": np.tile(per_pair, (1, horizon))}


def _smallest_max_expected_cost(pieces: dict, solver: str, options: dict | None) -> float:
    """min_π max_n v_{c_n}^π, by the LP min t s.t. v_{c_n} ≤ t with t = t⁺ − t⁻ (both ≥ 0)."""
    n_constraints, n_pairs = pieces["costs"].shape
    free = np.ones((n_constraints, 1))
    blocks: list[Any] = [sp.csr_matrix(pieces["costs"]), -free, free]
    # No block is a sparse array, so hstack returns a csr_matrix; the stubs cannot tell from a mixed list.
    inequality = cast(sp.csr_matrix, sp.hstack(blocks, format="csr"))
    equality = sp.hstack([pieces["equality"], sp.csr_matrix((pieces["equality"].shape[0], 2))], format="csr")
    objective = np.concatenate([np.zeros(n_pairs), [-1.0, 1.0]])
    solution = _solve_lp(
        _LinearProgram(objective, equality, pieces["rhs"], inequality, np.zeros(n_constraints)),
        solver,
        options,
        what="smallest-expected-cost",
        advice=_EXPECTED_ADVICE,
    )
    if solution.x is None:
        raise RuntimeError(
            f"solver: {solver} failed on the smallest-expected-cost LP with status {solution.status!r}; "
            f"{_EXPECTED_ADVICE}"
        )
    return float(solution.x[-2] - solution.x[-1])


#: What to try when an E-CMDP LP fails (it has no dual path: N constraints).
_EXPECTED_ADVICE = "try another LP backend (solver='CLARABEL', 'HIGHS' or 'SCIPY')"


def solve_expected_constrained(
    mdp: FiniteMDP,
    costs: CostsLike,
    solver: str = "CLARABEL",
    *,
    solver_options: dict | None = None,
    memory_budget: MemoryBudget = None,
    progress: bool = False,
) -> ConstrainedResult:
    """The E-CMDP optimum max_π v_r^π s.t. v_{c_n}^π(P_1) ≤ 0 for every n (Definition 4).

    The thresholds of a :class:`Costs` do not enter the constraints (Definition 4 has none, as in
    :func:`clhf_exact.engine.evaluation.expected_costs`); they only define the reported violation probability.

    Args:
        mdp: the MDP.
        costs: :class:`Costs` or an ``(N, S, A, S)`` array.
        solver: ``"CLARABEL"`` (default), ``"HIGHS"`` or ``"SCIPY"``: an LP is the only path here (there is no
            exact dual path for N expected constraints), and every backend stops at its feasibility tolerance
            (~1e-8), so a binding constraint may come back violated by that much: status ``"optimal_violating"``.
        solver_options: keyword arguments for ``cvxpy.Problem.solve`` or ``linprog``'s ``options``.
        memory_budget: bytes (int, or a string like ``"2GB"``) the LP solver may take; default
            :func:`clhf_exact.budget.memory_budget`.
        progress: show a bar of the stages (LP build, solve, exact re-evaluation).

    Returns:
        A :class:`ConstrainedResult` whose policy is a :class:`MarkovPolicy` ``(H, S, A)``; its status is
        ``"optimal"`` only if the exact re-evaluation has max_n v_{c_n} ≤ :data:`~clhf_exact._validation.ROUND_OFF` ·
        max(1, H·max|c|).

    Raises:
        ValueError: if no policy satisfies the constraints (the message states min_π max_n v_{c_n}^π), or if
            the LP's estimated solver memory exceeds the budget.
        RuntimeError: if the solver fails (the message names it).
    """
    solver = _check_solver(solver, LP_SOLVERS)
    costs = as_costs(costs, mdp=mdp)
    budget = memory_budget_bytes(memory_budget)
    with Stages(["LP build", f"LP ({solver})", "exact re-evaluation"], progress, "E-CMDP") as bar:
        return _solve_expected(mdp, costs, solver, solver_options, budget, bar)


def _solve_expected(
    mdp: FiniteMDP, costs: Costs, solver: str, solver_options: dict | None, budget: int, bar: Stages
) -> ConstrainedResult:
    n_pairs = mdp.horizon * mdp.n_states * mdp.n_actions
    _check_lp_memory(
        "E-CMDP",
        n_pairs,
        mdp.horizon * mdp.n_states + costs.n_constraints,
        n_pairs * (1 + costs.n_constraints) + mdp.horizon * int(np.count_nonzero(mdp.valid)),
        solver,
        budget,
        "use a shorter horizon or fewer constraints",
    )
    start = time.perf_counter()
    pieces = expected_lp_matrices(mdp, costs)
    lp = _LinearProgram(
        pieces["objective"],
        pieces["equality"],
        pieces["rhs"],
        sp.csr_matrix(pieces["costs"]),
        np.zeros(costs.n_constraints),
    )
    build_time = time.perf_counter() - start
    bar.next()
    solution = _solve_lp(lp, solver, solver_options, what="E-CMDP", advice=_EXPECTED_ADVICE)
    bar.next()
    if solution.x is None:
        if not solution.status.startswith("infeasible"):
            raise RuntimeError(
                f"solver: {solver} failed on the E-CMDP LP with status {solution.status!r}; {_EXPECTED_ADVICE}"
            )
        smallest = _smallest_max_expected_cost(pieces, solver, solver_options)
        raise ValueError(
            f"costs: the expected constraints max_n v_c_n <= 0 are infeasible ({solver} reports "
            f"{solution.status!r}): the smallest achievable max_n v_c_n is {smallest:.9g}; expected it <= 0"
        )
    shape = (mdp.horizon, mdp.n_states, mdp.n_actions)
    policy = MarkovPolicy(_normalise(solution.x.reshape(shape)))
    value, violation, cost_values = _evaluate(mdp, policy, costs)
    lp_value = float(lp.objective @ solution.x)
    lp_costs = pieces["costs"] @ solution.x
    discrepancy = _discrepancy((value, lp_value), (cost_values, lp_costs))
    gap = -float(np.max(cost_values))
    scale = max(1.0, mdp.horizon * float(np.max(np.abs(costs.values))))
    verdict, note = _verdict(solution.status, -gap, ROUND_OFF * scale, "max_n v_c_n <= 0", solver)
    message = (
        f"E-CMDP {verdict} ({solver}): return {value:.10g}, max_n v_c_n {-gap:.6g}; exact re-evaluation "
        f"differs from the solver's numbers by {discrepancy:.2e}{note}"
    )
    return ConstrainedResult(
        problem="E-CMDP",
        status=verdict,
        solver_status=solution.status,
        message=message,
        value=value,
        lp_value=lp_value,
        optimum=value,
        relative_gap=0.0,
        policy=policy,
        violation_probability=violation,
        lp_violation_probability=float("nan"),
        expected_costs=cost_values,
        lp_expected_costs=lp_costs,
        delta=None,
        multiplier=np.asarray(solution.multipliers, dtype=float),
        constraint_gap=gap,
        discrepancy=discrepancy,
        solver=solver,
        build_time=build_time,
        solve_time=solution.solve_time,
        solver_time=solution.solver_time,
        wall_time=build_time + solution.solve_time,
        n_variables=lp.n_variables,
        n_constraints=lp.n_constraints,
        iterations=solution.iterations,
    )


def optimal_value(mdp: FiniteMDP) -> float:
    """The unconstrained optimum max_π v_r^π(P_1) (Definition 2), by backward induction."""
    values, _ = _reward_optimal(check_mdp(mdp))
    return float(mdp.initial @ values[0])


def solve_unconstrained(
    mdp: FiniteMDP, costs: CostsLike | None = None, thresholds: ThresholdsLike | None = None
) -> ConstrainedResult:
    """The unconstrained optimum by backward induction, as a :class:`ConstrainedResult`.

    The policy is the deterministic Markov policy playing the first maximising action; with ``costs`` its
    violation probability and expected costs are reported (other optimal policies may violate less:
    :func:`clhf_exact.solvers.lagrangian.lagrangian_policy` at λ = 0 gives the least-violating one).
    """
    costs = None if costs is None else as_costs(costs, thresholds, check_mdp(mdp))
    start = time.perf_counter()
    values, actions = _reward_optimal(check_mdp(mdp))
    lp_value = float(mdp.initial @ values[0])
    solve_time = time.perf_counter() - start
    policy = MarkovPolicy.deterministic(actions, mdp.n_actions)
    value, violation, cost_values = _evaluate(mdp, policy, costs)
    discrepancy = _discrepancy((value, lp_value))
    n_constraints = 0 if costs is None else costs.n_constraints
    message = f"unconstrained optimum {value:.10g} (backward induction); re-evaluation differs by {discrepancy:.2e}"
    return ConstrainedResult(
        problem="unconstrained",
        status=OPTIMAL,
        solver_status=OPTIMAL,
        message=message,
        value=value,
        lp_value=lp_value,
        optimum=value,
        relative_gap=0.0,
        policy=policy,
        violation_probability=violation,
        lp_violation_probability=float("nan"),
        expected_costs=cost_values,
        lp_expected_costs=np.full(n_constraints, np.nan),
        delta=None,
        multiplier=float("nan"),
        constraint_gap=float("nan"),
        discrepancy=discrepancy,
        solver="BACKWARD_INDUCTION",
        build_time=0.0,
        solve_time=solve_time,
        solver_time=solve_time,
        wall_time=solve_time,
        n_variables=mdp.horizon * mdp.n_states * mdp.n_actions,
        n_constraints=mdp.horizon * mdp.n_states,
        iterations=mdp.horizon,
    )
