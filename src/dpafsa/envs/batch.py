"""W worlds of one scenario stepped together: the engine of every :mod:`dpafsa.envs` class.

A world is one Monte Carlo trial of the scenario: world ``w`` reset to trial
``k`` starts exactly where ``dpafsa compare`` starts trial k
(``SeedSequence(seed, spawn_key=(k,))`` split into the scenario's and the
run's generator, :func:`dpafsa.scenario.trial_rngs`), with the same
allocator, field, escape, sensing, faults and safety filter.

One call of :meth:`WorldBatch.step` runs the compiled stages of
``envs/_kernels.py`` over all worlds (sense, law, act, observe: no Python loop
per world per step); Python is entered per world only at allocation events
(the allocators are Python plug-ins; every ``alloc_period_s``) and for escape
draws (the run's generator).  A zero residual flies the simulator's
trajectory (``tests/test_envs.py`` checks it against ``dpafsa run``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dpafsa.control.controller import FormationController
from dpafsa.envs import _kernels as _k
from dpafsa.envs.layout import ObservationLayout
from dpafsa.formation.leader import leader_states
from dpafsa.scenario import build_problem, trial_rngs

__all__ = ["StepResult", "WorldBatch"]


@dataclass(frozen=True)
class StepResult:
    """What one step of W worlds returns (arrays are the batch's buffers: copy to keep).

    obs (W, N, D) float32; reward (W, N) float64; contact (W, N) bool; alive (W, N)
    bool; terminated (W,) bool (a contact with ``terminate_on_collision``, a
    non-finite state, or no vehicle alive); truncated (W,) bool (t_end reached).
    """

    obs: np.ndarray
    reward: np.ndarray
    contact: np.ndarray
    alive: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray


class WorldBatch:
    """W worlds of scenario ``config`` (a validated ``ScenarioConfig``).

    Parameters
    ----------
    config : the scenario; its ``env`` section sets the observation sizes, the
        action mode and the reward weights; ``run.method`` / ``run.field`` the
        method whose control input the residual is added to; ``run.seed`` the
        root seed of the trials.
    n_worlds : W >= 1.
    method, field, seed : override ``run.method``, ``run.field``, ``run.seed``.

    Raises
    ------
    ValueError : a scenario the compiled multi-world step cannot fly (the
        centralized safety filter, a MILP that tracks its plan, a field without
        compiled parameters), named in one line.
    """

    def __init__(
        self,
        config,
        *,
        n_worlds: int = 1,
        method: str | None = None,
        field: str | None = None,
        seed: int | None = None,
    ) -> None:
        if isinstance(n_worlds, bool) or not isinstance(n_worlds, int) or n_worlds < 1:
            raise ValueError(f"n_worlds: must be an integer >= 1, got {n_worlds!r}")
        self.config = config
        self.method = method if method is not None else config.run.method
        self.field = field if field is not None else config.run.field
        self.seed = int(seed if seed is not None else config.run.seed)
        env = config.env
        self.layout = ObservationLayout(
            env.observation.k_neighbours, env.observation.m_obstacle_points
        )
        self.mode = _k.ACTION_RESIDUAL if env.action == "residual" else _k.ACTION_FULL
        self.terminate_on_collision = bool(env.terminate_on_collision)
        probe = self._problem(0)[0]
        _check_supported(probe)
        self.n_worlds = w = n_worlds
        self.n_vehicles = n = probe.n_vehicles
        self.n_steps = probe.n_steps
        self.dt_s = probe.dt_s
        self.a_max_mps2 = float(probe.dynamics.a_max_mps2)
        r = env.reward
        self.reward_params = _k.Reward(
            float(r.formation_error), float(r.separation), float(r.effort), float(r.collision),
            float(probe.d_min_m), 2.0 * float(probe.r_o_m), float(probe.r_o_m),
        )  # fmt: skip
        epochs = probe.epochs
        s_max = max(int(e.slots.shape[0]) for e in epochs)
        e_max = max(int(np.asarray(e.topology.receivers).shape[0]) for e in epochs)
        ctrl = FormationController(probe, rng=np.random.default_rng(0))
        par, geom, ms, mc, prm = ctrl._static_args
        k1 = self.n_steps + 1
        self.worlds = _k.Worlds(
            np.zeros(w, np.int64), np.zeros((w, n, 3)), np.zeros((w, n, 3)),
            np.zeros((w, n), np.bool_), np.full((w, n), -1, np.int64), np.zeros((w, n)),
            np.zeros((w, k1, 3)), np.zeros((w, k1, 3)),
        )  # fmt: skip
        self.law = _k.Law(
            np.zeros((w, s_max, 3)), np.zeros(w, np.int64), np.zeros((w, e_max), np.int64),
            np.zeros((w, e_max), np.int64), np.zeros(w, np.int64), np.zeros((w, s_max), np.bool_),
            par, np.zeros((w, *geom.shape)), int(ms), int(mc), prm,
        )  # fmt: skip
        self.escape = _k.Escape(
            np.zeros((w, n)), np.zeros((w, n, 3)), np.zeros((w, n), np.bool_), np.zeros((w, n)),
            np.zeros((w, n), np.bool_), np.zeros((w, n)), np.zeros((w, n), np.int64),
            np.zeros((w, 2), np.int64),
        )  # fmt: skip
        self.sensing = _stack_sensing(probe, w)
        on, s_geom, s_ms, s_mc, s_prm, s_stats = ctrl.safety_args
        on = probe.safety is not None
        self.safety = _k.Safety(
            on, np.zeros((w, *s_geom.shape)), int(s_ms), int(s_mc), s_prm,
            np.zeros((w, s_stats.shape[0])),
        )  # fmt: skip
        self.controllers: list[FormationController | None] = [None] * w
        self.problems = [None] * w
        self.trial = np.full(w, -1, np.int64)
        self.next_event = np.full(w, -np.inf)
        d = self.layout.size
        self.u_law = np.zeros((w, n, 3))
        self.u_cmd = np.zeros((w, n, 3))
        self.u_applied = np.zeros((w, n, 3))
        self.obs = np.zeros((w, n, d), np.float32)
        self.reward = np.zeros((w, n))
        self.contact = np.zeros((w, n), np.bool_)
        self.finite = np.ones(w, np.bool_)
        self.n_allocations = np.zeros(w, np.int64)
        self.alloc_times_s: list[list[float]] = [[] for _ in range(w)]
        self.alloc_status: list[dict[str, int]] = [{} for _ in range(w)]
        self._due = np.zeros(w, np.bool_)
        self._n_due = np.zeros(w, np.int64)
        self._no_draws = np.zeros((0, 5))
        self._zero_i = np.zeros(w, np.int64)

    # ------------------------------------------------------------------ worlds
    def _problem(self, trial: int):
        scen_rng, sim_rng = trial_rngs(self.seed, int(trial))
        return build_problem(self.config, method=self.method, field=self.field, rng=scen_rng), (
            sim_rng
        )

    def reset(self, worlds: np.ndarray, trials: np.ndarray) -> StepResult:
        """Reset ``worlds`` (indices) to Monte Carlo trials ``trials``; others are untouched."""
        worlds = np.asarray(worlds, dtype=np.int64).reshape(-1)
        trials = np.asarray(trials, dtype=np.int64).reshape(-1)
        for w, k in zip(worlds.tolist(), trials.tolist(), strict=True):
            self._reset_world(w, k)
        todo = np.zeros(self.n_worlds, np.bool_)
        todo[worlds] = True
        self._prepare(todo)
        self.u_applied[todo] = 0.0
        return self._observe(todo)

    def _reset_world(self, w: int, trial: int) -> None:
        if trial < 0:
            raise ValueError(f"trial: must be an integer >= 0, got {trial}")
        problem, sim_rng = self._problem(trial)
        ctrl = FormationController(problem, rng=sim_rng)
        n, wo, law = self.n_vehicles, self.worlds, self.law
        wo.k[w] = 0
        wo.p[w] = problem.p0
        wo.v[w] = problem.v0
        wo.fail_t[w] = problem.fail_time_s if problem.fail_time_s is not None else np.inf
        wo.lp[w], wo.lv[w] = leader_states(problem.leader, np.arange(self.n_steps + 1) * self.dt_s)
        wo.slot_of[w] = -1
        wo.alive[w] = True
        ctrl.slot_of = wo.slot_of[w]  # one memory: the allocator writes the kernels' array
        law.geom[w] = ctrl._static_args[1]
        e, esc = ctrl.escape, self.escape
        for name, attr in (
            ("timer", "timer_s"), ("direction", "direction"), ("active", "active"),
            ("active_since", "active_since_s"), ("pending", "pending"),
            ("retry_left", "retry_left_s"), ("n_prop", "n_proposals"), ("counts", "counts"),
        ):  # fmt: skip
            stacked = getattr(esc, name)
            stacked[w] = getattr(e, attr)
            setattr(e, attr, stacked[w])
        if self.safety.on:
            self.safety.geom[w] = ctrl.safety_args[1]
            self.safety.stats[w] = 0.0
            ctrl.safety_stats = self.safety.stats[w]
        _load_sensing(self.sensing, w, problem, sim_rng, n)
        self.controllers[w] = ctrl
        self.problems[w] = problem
        self.trial[w] = trial
        self.next_event[w] = -np.inf
        self.n_allocations[w] = 0
        self.alloc_times_s[w] = []
        self.alloc_status[w] = {}
        self._load_epoch(w)

    def _load_epoch(self, w: int) -> None:
        ctrl, law = self.controllers[w], self.law
        s = ctrl._slots.shape[0]
        topo = ctrl.topology
        e = np.asarray(topo.receivers).shape[0]
        law.slots[w, :s] = ctrl._slots
        law.n_slots[w] = s
        law.receivers[w, :e] = topo.receivers
        law.senders[w, :e] = topo.senders
        law.n_edges[w] = e
        law.pinned[w, :s] = topo.pinned

    # ------------------------------------------------------------------ the step
    def step(self, action: np.ndarray, todo: np.ndarray | None = None) -> StepResult:
        """One control step of the worlds in ``todo`` (all by default) with ``action`` (W, N, 3).

        ``action`` [m/s^2]: the residual added to the method's input, or the whole
        input (``env.action``); each component is clipped to +-a_max and each
        vehicle's input to |u| <= a_max.
        """
        w = self.n_worlds
        todo = np.ones(w, np.bool_) if todo is None else np.asarray(todo, dtype=np.bool_)
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (w, self.n_vehicles, 3):
            raise ValueError(f"action: expected shape ({w}, {self.n_vehicles}, 3), got {a.shape}")
        a = np.clip(a, -self.a_max_mps2, self.a_max_mps2)
        if not np.all(np.isfinite(a[todo])):
            raise ValueError("action: must be finite")
        self._law(todo)
        _k.act_worlds(
            todo, self.worlds, self.law, self.sensing, self.safety, self.mode, self.u_law, a,
            self.u_cmd, self.u_applied, self.finite,
        )  # fmt: skip
        self._prepare(todo)
        return self._observe(todo)

    def _law(self, todo: np.ndarray) -> None:
        """Stage 2 with its escape draws: worlds that need random numbers get them and rerun."""
        _k.control_worlds(
            todo, self.worlds, self.law, self.escape, self.sensing, self._no_draws,
            self._zero_i, self._zero_i, self.u_law, self._n_due,
        )  # fmt: skip
        while self._n_due.any():
            again = self._n_due > 0
            idx = np.flatnonzero(again)
            draws = [self.controllers[w].escape_draws(int(self._n_due[w])) for w in idx]
            count = np.zeros(self.n_worlds, np.int64)
            count[idx] = self._n_due[idx]
            start = np.concatenate([[0], np.cumsum(count)[:-1]]).astype(np.int64)
            _k.control_worlds(
                again, self.worlds, self.law, self.escape, self.sensing,
                np.ascontiguousarray(np.concatenate(draws)), start, count, self.u_law,
                self._n_due,
            )  # fmt: skip

    def _prepare(self, todo: np.ndarray) -> None:
        """Stage 1 at each world's new step, then the allocations due (Python, per world)."""
        _k.sense_worlds(
            todo, self.worlds, self.law, self.sensing, self.n_steps, self.next_event, self._due
        )
        for w in np.flatnonzero(self._due):
            self._allocate(int(w))

    def _allocate(self, w: int) -> None:
        ctrl, wo = self.controllers[w], self.worlds
        k = int(wo.k[w])
        t = k * self.dt_s
        if ctrl.apply_due_changes(t):
            self._load_epoch(w)
        if self.sensing.on:
            held = self.sensing.held[w]
            pa, va = held[:, :3].copy(), held[:, 3:].copy()
        else:
            pa, va = wo.p[w], wo.v[w]
        res, elapsed = ctrl._allocate(t, pa, va, wo.fail_t[w] > t, wo.lp[w, k], wo.lv[w, k])
        self.next_event[w] = min(ctrl._next_alloc_s, ctrl.next_change_s())
        self.n_allocations[w] += 1
        self.alloc_times_s[w].append(elapsed)
        key = str(res.status)
        self.alloc_status[w][key] = self.alloc_status[w].get(key, 0) + 1

    def _observe(self, todo: np.ndarray) -> StepResult:
        lay = self.layout
        _k.observe_worlds(
            todo, self.worlds, self.law, self.reward_params, lay.k_neighbours,
            lay.m_obstacle_points, self.u_applied, self.obs, self.reward, self.contact,
        )  # fmt: skip
        wo = self.worlds
        collided = self.contact.any(axis=1) if self.terminate_on_collision else False
        terminated = todo & (collided | ~self.finite | ~wo.alive.any(axis=1))
        truncated = todo & ~terminated & (wo.k >= self.n_steps)
        return StepResult(self.obs, self.reward, self.contact, wo.alive, terminated, truncated)

    def slot_numbers(self, w: int) -> np.ndarray:
        """World w's slots in the numbering of ``Problem.all_slots`` (-1: none or dead)."""
        return self.controllers[w].global_slot_of(self.worlds.alive[w])


def _check_supported(problem) -> None:
    safety = getattr(problem, "safety", None)
    if safety is not None and safety.mode != "decentralized":
        raise ValueError(
            "safety.filter: dpafsa.envs flies the compiled step; allowed: none, decentralized "
            f"(got {safety.mode})"
        )
    if getattr(problem.allocator, "track", "slot") == "plan":
        raise ValueError("allocation.milp.track: dpafsa.envs needs 'slot' (got 'plan')")
    kp = getattr(problem.field, "_kernel_params", None)
    if not callable(kp) or kp() is None:
        raise ValueError("field: dpafsa.envs needs a field with compiled parameters")


def _stack_sensing(problem, w: int) -> _k.Sensing:
    """Sensing buffers for W worlds, shaped by ``problem``'s sensing (empty when exact)."""
    n = problem.n_vehicles
    sens = getattr(problem, "sensing", None)
    if sens is None:
        return _k.Sensing(
            False, np.zeros(0, np.int64), np.zeros((w, 0, n, 6)), np.zeros((w, 1), np.int64),
            np.zeros((w, n, 6)), False, np.zeros((w, 1, 0, 6)), np.full((w, 1), -1, np.int64),
            np.zeros((w, 0, 0, 6)), np.zeros((w, 0, 0), np.int64),
            np.tile(np.array([0, -1], np.int64), (w, 1)), 0, 0.0, np.zeros((w, n), np.uint64),
            False,
        )  # fmt: skip
    from dpafsa.sensing import draw_sensing, new_state

    d = draw_sensing(
        sens, np.random.default_rng(0), n_vehicles=n, dt_s=problem.dt_s, n_steps=problem.n_steps
    )
    st = new_state(d)

    def z(a):
        return np.zeros((w, *np.shape(a)), dtype=np.asarray(a).dtype)

    return _k.Sensing(
        True, np.ascontiguousarray(d.meas_steps, np.int64), z(d.errors), z(st.cursor),
        z(st.held), bool(d.exchange), z(st.ring), z(st.ring_m), z(st.last_rx), z(st.rx_step),
        z(st.marks), int(d.latency_steps), float(d.loss_p), z(d.loss_seeds), bool(d.compensate),
    )  # fmt: skip


def _load_sensing(stack: _k.Sensing, w: int, problem, sim_rng, n: int) -> None:
    """World w's sensing draws from its run generator (as ``simulate`` draws them) and fresh
    buffers."""
    if not stack.on:
        return
    from dpafsa.sensing import draw_sensing, new_state

    d = draw_sensing(
        problem.sensing, sim_rng, n_vehicles=n, dt_s=problem.dt_s, n_steps=problem.n_steps
    )
    st = new_state(d)
    stack.errors[w] = d.errors
    stack.loss_seeds[w] = d.loss_seeds
    stack.cursor[w] = st.cursor
    stack.held[w] = st.held
    stack.ring[w] = st.ring
    stack.ring_m[w] = st.ring_m
    stack.last_rx[w] = st.last_rx
    stack.rx_step[w] = st.rx_step
    stack.marks[w] = st.marks
