"""One compiled pass per shielded step: env and CCBF shield together (numba, optional).

Used by :class:`agents.vec_env.SwarmVecEnv` (E copies) and by ``CCBFShield`` around ``swarm_comm_v0``
(:meth:`envs.swarm_comm.env.SwarmCommEnv.step_shielded`, one copy). The composed step runs ten compiled
loops and some thirty numpy calls, each a pass over all ``E·n`` rows: mix, filter, move, pose terms,
innovation, k-NN, edges, observations, fields. Each call costs ~1–5 µs at n = 8, every pass re-reads and
re-writes the rows, and the filter and the move each evaluate the same ``sin(ω dt/2)``,
``cos(θ + ω dt/2)`` and ``sin(θ + ω dt/2)``. This kernel does the whole step swarm by swarm, with one
swarm's rows in cache:

1. **mix** over the current k-NN union graph (the edges read off an adjacency matrix of the slots up to
   ``ADJ_MAX`` robots, else built by :mod:`~envs.swarm_comm.graph_kernels`' counting sort; either way in
   the lexicographic order of :func:`envs.swarm_comm.graph.edges_from_slots_batched`; flows accumulated
   as :func:`ccbf_marl.consensus_kernels.mix` does);
2. **filter** every robot (:func:`ccbf_marl.kernels._robot`, the fused filter itself);
3. **move** and score it (the arithmetic of :func:`envs.swarm_comm.world_kernels._advance`, reusing
   the filter's arc, which is the same floating-point expression of the same values);
4. **innovate** ``y ← w + φ(x⁺) − φ(x)``;
5. the new **k-NN** slots in the ``(distance, index)`` order of :func:`envs.swarm_comm.graph.k_nearest`:
   by branch-free rank counts up to ``RANK_MAX`` robots, by graph_kernels' insertion brute force up to
   ``GRID_MIN``, above it by its exact cell grid (the brute force where a swarm is too unbalanced for a
   grid, where the composed step takes an exact KD-tree selection: the same slots);
6. the **observations** and the shield's **fields** (:func:`world_kernels._observe`,
   :func:`ccbf_marl.consensus_kernels._features`) into the caller's float32 buffer.

Same operations on the same values in the same order, so the result equals the composed step bit for
bit (``tests/envs/test_shielded_kernels.py`` steps both side by side and compares every array, and the
uncompiled loop, ``backend="python"``, with the compiled one; ``tests/shield/test_fast_paths.py`` does
the same through ``CCBFShield``). Where it applies: the disk comm model (the OR barrier), unicycle,
``graph="knn"``, 2 ≤ n ≤ ``FUSED_MAX`` robots per copy, no faults; elsewhere the composed step runs. The
probability model is left to the composed step because its link uses numpy's ``exp``, which may differ
from libm's by an ulp.
"""

from __future__ import annotations

import math

import numpy as np

from ccbf_marl import consensus_kernels
from ccbf_marl import kernels as filter_kernels
from ccbf_marl.kernels import MODE_CODES
from ccbf_marl.safety_filter import FilterResult
from ccbf_marl.shield_core import OBS_CLIP
from ccbf_marl.solvers import INFEASIBLE, SOLVER_FAILED
from envs.swarm_comm import graph_kernels
from envs.swarm_comm.graph import BRUTE_MAX
from envs.swarm_comm.world_kernels import arc, obs_row, score, wrap_angle

try:
    import numba
    from numba import prange  # plain range outside a parallel compile
except ImportError:  # pragma: no cover - exercised where numba is absent
    numba, prange = None, range

HAVE_NUMBA = numba is not None

# S: the scalars, packed (fewer arguments to dispatch)
S_N, S_RHO, S_GAMMA, S_DT, S_VMAX, S_WMAX, S_KDT, S_MODE, S_PENALTY, S_FEAT_CLIP, S_OBS_CLIP, S_RANGE2 = \
    range(12)
# F: per-row float outputs; B: per-row bool outputs
F_COS, F_SIN, F_DGOAL, F_LINK, F_SQ, F_REWARD, F_EST, F_DELTA, F_EST_AFTER = range(9)
B_INSIDE, B_CLIPPED, B_INTERVENED = range(3)

FUSED_MAX = 4096  # most robots per copy the fused step takes (measured 1.1× the composed step at 3000,
                  # 1.0× at 10000 on 2 cores; and the composed step's loops thread from 20000 rows)
ADJ_MAX = 64      # mix on an n × n adjacency matrix up to this many robots, else on an edge list
RANK_MAX = 16     # k-NN by O(n³) branch-free rank counts up to this many robots, else by insertion
# the threaded build is a candidate from this many rows (E·n) and two copies, where numba has more than one
# thread (ccbf_marl.kernels.BuildChooser then runs whichever is faster). With the second core free it gave
# 0.71× the serial speed at 8 × 8 rows, 1.09× at 32 × 8, 1.46× at 64 × 8, 1.87× at 1024 × 8 on 2 cores
# (NUMBA_NUM_THREADS=1 or numba.set_num_threads(1) keeps every step serial)
PARALLEL_MIN_ROWS = 512
_CHOOSERS: dict = {}
GRID_MIN = BRUTE_MAX   # ... and above this many by the cell grid (as graph.k_nearest)


def _step(n, poses, y, phi, d_prev, reached, slots, mask, u_nom, P, W, goal, base, S,
         o_poses, o_y, o_phi, o_slots, o_mask, o_rel, o_u, o_status, o_f, o_b, o_obs, o_met, o_count,
         chunks):
    """The step loop (module docstring): plain Python as it stands (``backend="python"``, calling the
    compiled pieces ``_robot``, ``_edges_of``, ``_knn_of``, ``_grid_of``, ``_mix_of``), compiled by the builds
    below. Module-level, not a closure over those dispatchers: numba keys its on-disk cache by a
    closure's contents, and a dispatcher's pickle holds a per-process id, so a closure was compiled
    again (seconds) in every new process."""
    rows, k = slots.shape
    E = rows // n
    swarm, rho, gamma, dt = S[S_N], S[S_RHO], S[S_GAMMA], S[S_DT]
    vmax, wmax, kdt, mode = S[S_VMAX], S[S_WMAX], S[S_KDT], int(S[S_MODE])
    penalty, feat_clip, obs_clip, range2 = S[S_PENALTY], S[S_FEAT_CLIP], S[S_OBS_CLIP], S[S_RANGE2]
    # world constants (world_kernels.advance_params)
    r2 = W[4]
    ox, oy, s2, eps_b = P[1], P[2], P[3], P[4]
    k_eff = min(k, n - 1)
    ppc = GRID_PPC[0] + GRID_PPC[1] * k            # the grid's robots per cell (knn_grid's default)
    counts = np.zeros((chunks, 3), dtype=np.int64)
    # the copies in `chunks` contiguous runs, one per thread in the threaded build (each its own
    # scratch arrays); the copies are independent, so any split gives the same bits
    for chunk in prange(chunks):
        dense = n <= ADJ_MAX                          # mix on an adjacency matrix, else on an edge list
        adj = np.zeros((n, n) if dense else (1, 1), dtype=np.bool_)
        local = np.empty((n, k), dtype=np.int64)      # one swarm's slots as local indices (edge list)
        e_buf = np.empty((n * k, 2), dtype=np.intp)
        w_loc = np.empty((n, 1))                      # one swarm's mixed values (edge list)
        p_loc = np.empty((1, n, 2))                   # one swarm's positions, and its k-NN above RANK_MAX
        l_slots = np.empty((1, n, k), dtype=np.int64)
        l_mask = np.empty((1, n, k), dtype=np.bool_)
        l_rel = np.empty((1, n, k, 2))
        deg = np.empty(n)
        into_lo = np.empty(n)
        into_hi = np.empty(n)
        xs, ys = np.empty(n), np.empty(n)
        best_d = np.empty(k_eff + 1)                  # slot k_eff: where ranks ≥ k_eff are dropped
        best_j = np.empty(k_eff + 1, dtype=np.int64)
        dist = np.empty(n)
        D = 7 + 3 * k                                 # the env's observation columns; then the fields
        n_intervened, n_fallback, n_bad = 0, 0, 0
        for e in range(chunk * E // chunks, (chunk + 1) * E // chunks):
            o = e * n
            # 1. mix over the union of the k-NN slots (edges i < j in lexicographic order)
            if dense:
                adj[:, :] = False
                for i in range(n):
                    for s in range(k):
                        if mask[o + i, s]:
                            j = slots[o + i, s] - o
                            adj[i, j] = True
                            adj[j, i] = True
                for i in range(n):
                    c = 0.0
                    for j in range(n):
                        if adj[i, j] and j != i:
                            c += 1.0
                    deg[i] = c
                    into_lo[i] = 0.0
                    into_hi[i] = 0.0
                for i in range(n):
                    for j in range(i + 1, n):
                        if adj[i, j]:
                            eps = min(kdt, 1.0 / (1.0 + max(deg[i], deg[j])))
                            f = eps * (y[o + j] - y[o + i])
                            into_lo[i] += f
                            into_hi[j] += -f
            else:   # the edges from graph_kernels' counting sort (n² is too many), mixed by the composed
                for i in range(n):   # step's own loop (consensus_kernels._mix) into w_loc
                    for s in range(k):
                        local[i, s] = slots[o + i, s] - o
                m_e = _edges_of(local, mask[o:o + n], e_buf)
                _mix_of(y[o:o + n].reshape(n, 1), e_buf[:m_e], kdt, w_loc)
            met = False
            for i in range(n):
                r = o + i
                w_r = y[r] + (into_lo[i] + into_hi[i]) if dense else w_loc[i, 0]
                # 2. the filter (sampled and off: the mixed value; continuous: the robot's own y)
                z = y[r] if mode == filter_kernels.CONTINUOUS else w_r
                x0, y0, th = poses[r, 0], poses[r, 1], poses[r, 2]
                v, om, st, est, dv, cl, dx, dy = _robot(x0, y0, th, z, phi[r], u_nom[r, 0], u_nom[r, 1],
                                                       swarm, rho, gamma, dt, vmax, wmax, P, mode)
                o_u[r, 0] = v
                o_u[r, 1] = om
                o_status[r] = st
                o_f[F_EST, r] = est
                o_f[F_DELTA, r] = dv
                o_b[B_CLIPPED, r] = cl
                itv = dv > 0.0 and st != filter_kernels.INVALID_NOMINAL
                o_b[B_INTERVENED, r] = itv
                n_intervened += itv
                n_fallback += st == INFEASIBLE or st == SOLVER_FAILED
                # 3. move (the env clips again: the filtered action is inside, nothing changes) and score
                if not (0.0 <= v <= vmax and -wmax <= om <= wmax):   # (NaN fails too) cannot happen by
                    n_bad += 1                                        # construction; the caller raises
                vv = min(max(v, 0.0), vmax)
                ww = min(max(om, -wmax), wmax)
                if not (dx == dx) or ww != om:        # no arc from the filter (or not this ω): compute it
                    dx, dy = arc(ww, th, dt)
                x1, y1 = x0 + vv * dx, y0 + vv * dy
                th1 = wrap_angle(th + ww * dt)
                o_poses[r, 0], o_poses[r, 1], o_poses[r, 2] = x1, y1, th1
                o_f[F_COS, r], o_f[F_SIN, r] = math.cos(th1), math.sin(th1)
                d, q2, first, rew = score(x1, y1, vv, ww, d_prev[r], reached[r], W)
                o_f[F_DGOAL, r], o_f[F_SQ, r] = d, q2
                reached[r] = reached[r] or first
                inside = q2 <= r2
                met = met or inside
                o_b[B_INSIDE, r] = inside
                o_f[F_LINK, r] = 1.0 if inside else 0.0
                o_f[F_REWARD, r] = rew - penalty * dv if penalty != 0.0 else rew
                # 4. innovate with φ at the new pose (OrBarrier.phi)
                px, py = x1 - ox, y1 - oy
                phi1 = max(s2 - (px * px + py * py), 0.0)
                o_y[r] = w_r + (phi1 - phi[r])
                o_phi[r] = phi1
                o_f[F_EST_AFTER, r] = swarm * o_y[r] - eps_b
            o_met[e] = met
            # 5. the k nearest at the new poses, by (squared distance, index): robot j's rank among i's
            # candidates counted without branches, then slot rank ← j (a rank ≥ k goes to a spare slot)
            for i in range(n):
                xs[i], ys[i] = o_poses[o + i, 0], o_poses[o + i, 1]
            if n > RANK_MAX:    # O(n³) ranks are too many: graph_kernels' exact searches, the same order
                for i in range(n):
                    p_loc[0, i, 0], p_loc[0, i, 1] = xs[i], ys[i]
                # the cell grid above GRID_MIN (its auto lines); brute force by insertion below, or where
                # the swarm is too unbalanced for a grid (the composed step takes a KD-tree there)
                if n <= GRID_MIN or not _grid_of(p_loc[0], k, range2, ppc, l_slots[0], l_mask[0],
                                                l_rel[0]):
                    _knn_of(p_loc, k, range2, l_slots, l_mask, l_rel)
                for i in range(n):
                    for s in range(k):
                        o_slots[o + i, s] = o + l_slots[0, i, s]
                        o_mask[o + i, s] = l_mask[0, i, s]
                        o_rel[o + i, s, 0], o_rel[o + i, s, 1] = l_rel[0, i, s, 0], l_rel[0, i, s, 1]
            for i in range(n if n <= RANK_MAX else 0):
                xi, yi = xs[i], ys[i]
                for j in range(n):
                    ddx = xs[j] - xi
                    ddy = ys[j] - yi
                    dist[j] = ddx * ddx + ddy * ddy
                dist[i] = math.inf                     # never a candidate (ranks after every real one)
                for j in range(n):
                    dj = dist[j]
                    rank = 0
                    for m in range(n):
                        dm = dist[m]
                        rank += (dm < dj) | ((dm == dj) & (m < j))
                    rank = min(rank, k_eff)
                    best_j[rank] = j
                    best_d[rank] = dj
                r = o + i
                for s in range(k):
                    if s < k_eff and (range2 < 0.0 or best_d[s] <= range2):
                        j = best_j[s]
                        o_slots[r, s] = o + j
                        o_mask[r, s] = True
                        o_rel[r, s, 0] = xs[j] - xi
                        o_rel[r, s, 1] = ys[j] - yi
                    else:
                        o_slots[r, s] = r
                        o_mask[r, s] = False
                        o_rel[r, s, 0] = 0.0
                        o_rel[r, s, 1] = 0.0
            # 6. observations (robot frame, as the numpy path's complex product) and the shield's fields
            for i in range(n):
                r = o + i
                obs_row(o_obs, r, o_poses[r, 0], o_poses[r, 1], o_f[F_COS, r], o_f[F_SIN, r], goal, base,
                        o_f[F_LINK, r], o_rel, o_mask, obs_clip)
                o_obs[r, D] = min(max(o_y[r], -feat_clip), feat_clip)
                o_obs[r, D + 1] = min(max(o_f[F_EST_AFTER, r], -feat_clip), feat_clip)
                for s in range(k):
                    on = 1.0 if o_mask[r, s] else 0.0
                    o_obs[r, D + 2 + s] = min(max(o_y[o_slots[r, s]] * on, -feat_clip), feat_clip)
        counts[chunk, 0], counts[chunk, 1], counts[chunk, 2] = n_intervened, n_fallback, n_bad
    for c in range(3):
        o_count[c] = counts[:, c].sum()



# the per-robot pieces: compiled (numba dispatchers, called from the compiled builds as from plain Python)
_robot, _edges_of, _knn_of, _grid_of, _mix_of = (
    (filter_kernels._robot_jit, graph_kernels._edges_large_jit, graph_kernels._knn_jit,
     graph_kernels._grid_auto_jit, consensus_kernels._mix_jit) if HAVE_NUMBA else
    (filter_kernels._robot, graph_kernels._edges_large, graph_kernels._knn, graph_kernels._grid_auto,
     consensus_kernels._mix))
GRID_PPC = graph_kernels.GRID_PPC
_STEP_PY = _step
if HAVE_NUMBA:
    _STEP_JIT = numba.njit(cache=True)(_step)
    # the threaded build: the copies split into one run per thread (the same bits as the serial one),
    # under its own name for numba's disk cache (copy_function)
    _STEP_PAR = numba.njit(cache=True, parallel=True)(filter_kernels.copy_function(_step, "_step_threaded"))
else:  # pragma: no cover
    _STEP_JIT = _STEP_PAR = None


def applies(config, core, barrier) -> bool:
    """Whether this kernel computes exactly the composed step of ``core`` (a
    :class:`~ccbf_marl.shield_core.ShieldCore`) on an env of ``config`` whose barrier is ``barrier``: the
    cases of the module docstring (numba, unicycle, disk model, ``graph="knn"``, no faults,
    2 ≤ n ≤ FUSED_MAX), the env's own barrier, the fused filter, no failure tracking."""
    return (HAVE_NUMBA and config.dynamics == "unicycle" and config.comm_model == "disk"
            and config.graph == "knn" and not config.faults and 2 <= config.n_robots <= FUSED_MAX
            and core.barrier is barrier and core.filter.fused and core.n == config.n_robots
            and core.consensus.flows is None and core.mode in MODE_CODES)


def pack_scalars(swarm, rho, gamma, dt, v_max, w_max, kdt, mode, penalty, feat_clip, obs_clip,
                 neighbour_range) -> np.ndarray:
    """The step's scalars in the ``S_*`` order: the filter's n, ρ, γ, dt, bounds; the consensus' k_L·dt;
    the filter mode; the intervention penalty λ; the fields' and the observations' clip; the neighbour
    range (``None``: no range cut)."""
    range2 = -1.0 if neighbour_range is None else float(neighbour_range) ** 2
    return np.array([swarm, rho, gamma, dt, v_max, w_max, kdt, mode, penalty, feat_clip, obs_clip, range2],
                    dtype=np.float64)


def scalars_of(core, config, penalty: float = 0.0) -> np.ndarray:
    """:func:`pack_scalars` of a :class:`~ccbf_marl.shield_core.ShieldCore` and an env config, read at
    call time (so a change to the core's filter or consensus parameters takes effect on the next step, as
    in the composed step)."""
    f, c = core.filter, core.consensus
    return pack_scalars(swarm=f.n, rho=f.rho, gamma=f.gamma, dt=f.dt, v_max=f.dynamics.v_max,
                        w_max=f.dynamics.w_max, kdt=c.k_L * c.dt, mode=MODE_CODES[core.mode], penalty=penalty,
                        feat_clip=OBS_CLIP, obs_clip=config.obs_clip, neighbour_range=config.neighbour_range)


class FusedStep:
    """What one fused step returns (arrays over the ``E·n`` rows; see :func:`step`)."""

    __slots__ = ("b", "count", "f", "mask", "met", "obs", "phi", "poses", "rel", "slots", "status", "u", "y")

    def __init__(self, rows: int, k: int, width: int, n_envs: int) -> None:
        self.poses, self.y, self.phi = np.empty((rows, 3)), np.empty(rows), np.empty(rows)
        self.slots, self.mask = np.empty((rows, k), dtype=np.intp), np.empty((rows, k), dtype=np.bool_)
        self.rel, self.u = np.empty((rows, k, 2)), np.empty((rows, 2))
        self.status = np.empty(rows, dtype=np.int8)
        self.f, self.b = np.empty((9, rows)), np.empty((3, rows), dtype=np.bool_)
        self.obs = np.empty((rows, width), dtype=np.float32)
        self.met = np.empty(n_envs, dtype=np.bool_)
        # robots the filter intervened on, robots in fallback, filtered actions not finite and in bounds
        self.count = np.empty(3, dtype=np.int64)


def results(out: FusedStep, dynamics) -> tuple:
    """``(FilterResult, pose terms)`` of a fused step, the terms in the order of
    :func:`envs.swarm_comm.world.pose_terms`. Raises RuntimeError if a filtered action is not finite and
    inside ``dynamics``' box (it cannot happen by construction; a bug must not pass silently)."""
    if out.count[2]:
        bad = dynamics.clip(out.u)[1]                 # out of bounds or NaN (NaN != its clip)
        raise RuntimeError(f"safety filter produced invalid actions in rows {np.flatnonzero(bad)[:10]}: "
                           f"{out.u[bad][:10].tolist()}")
    f, b = out.f, out.b
    res = FilterResult(out.u, out.status, b[B_INTERVENED], b[B_CLIPPED], f[F_DELTA], f[F_EST])
    return res, ((f[F_COS], f[F_SIN]), f[F_DGOAL], b[B_INSIDE], f[F_LINK], f[F_SQ])


def step(n, poses, y, phi, d_prev, reached, slots, mask, u_nom, radial_params, world_params, goal, base,
         scalars, n_envs: int, width: int, backend: str = "auto", threads: int | None = None) -> FusedStep:
    """One shielded step of ``n_envs`` stacked swarms of ``n`` robots (module docstring).

    ``y``/``phi`` ``(E·n,)`` the consensus values and ``φ`` at ``poses``; ``slots``/``mask`` the current
    k-NN graph (stacked-row indices); ``reached`` is updated in place; ``scalars`` packed as ``S_*``.
    ``width`` = the env's ``7 + 3k`` columns + the shield's ``k + 2``. ``backend``: ``"auto"`` (compiled;
    from ``PARALLEL_MIN_ROWS`` rows and two copies serial or threaded, whichever runs faster here:
    ``ccbf_marl.kernels.BuildChooser``), ``"numba"`` (compiled, serial),
    ``"parallel"`` (compiled, threaded) or ``"python"`` (the same loop uncompiled, for tests).
    ``threads``: how many runs of copies the threaded build splits the batch into (default: numba's
    thread count)."""
    rows, k = slots.shape
    out = FusedStep(rows, k, width, n_envs)
    if backend in ("numba", "parallel") and _STEP_JIT is None:
        raise ImportError(f"backend={backend!r} needs numba: pip install 'ccbf-marl[fast]'")
    if backend not in ("auto", "numba", "parallel", "python"):
        raise ValueError(f"backend must be 'auto', 'numba', 'parallel' or 'python', got {backend!r}")
    args = (int(n), poses, y, phi, d_prev, reached, slots, mask, u_nom, radial_params, world_params, goal,
            base, scalars, out.poses, out.y, out.phi, out.slots, out.mask, out.rel, out.u, out.status, out.f,
            out.b, out.obs, out.met, out.count)
    if backend == "python" or _STEP_JIT is None:
        _STEP_PY(*args, 1)
        return out
    if backend == "parallel" or (backend == "auto" and rows >= PARALLEL_MIN_ROWS and n_envs >= 2):
        threads = threads or numba.get_num_threads()   # (~1 µs: asked only where threads may run)
        chunks = max(1, min(int(n_envs), threads))
        if backend == "parallel":
            _STEP_PAR(*args, chunks)
            return out
        if threads > 1:   # serial or threaded, whichever runs faster here now (kernels.BuildChooser)
            filter_kernels.run_chosen(_CHOOSERS, (rows, int(n), chunks), (_serial, _STEP_PAR), *args, chunks)
            return out
    _STEP_JIT(*args, 1)
    return out


def _serial(*args):
    """The serial build with the threaded build's arguments (the run count is ignored: one run)."""
    _STEP_JIT(*args[:-1], 1)
