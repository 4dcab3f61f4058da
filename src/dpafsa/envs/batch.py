"""W worlds of one scenario stepped together: the engine of every :mod:`dpafsa.envs` class.

A world is one Monte Carlo trial of the scenario: world ``w`` reset to trial
``k`` starts exactly where ``dpafsa compare`` starts trial k
(``SeedSequence(seed, spawn_key=(k,))`` split into the scenario's and the
run's generator, :func:`dpafsa.scenario.trial_rngs`), with the same
allocator, field, escape, sensing, faults and safety filter.

One call of :meth:`WorldBatch.step` runs the compiled multi-world stages of
``envs/_kernels.py`` (sense, law, act, observe: each loops over the worlds and
calls the stages of :mod:`dpafsa.control.pipeline`; no Python loop per world
per step); the built-in allocators run inside it (the pipeline's allocate
stage, on each world's PCG64 stream).  Python is entered per world only for
allocation events the allocate stage cannot run (a plug-in allocator, a
formation change) and for escape draws (the run's generator; each world's
PCG64 state lives in its ``AllocationState`` between Python's uses).  A zero
residual flies the simulator's trajectory (``tests/test_envs.py`` checks it
against ``dpafsa run``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import typeof
from numba.typed import List

from dpafsa.allocation.pcg64 import export_state, import_state
from dpafsa.control import structures
from dpafsa.control.controller import FormationController
from dpafsa.control.structures import Mission, VehicleState
from dpafsa.envs import _kernels as _k
from dpafsa.envs.layout import ObservationLayout
from dpafsa.formation.leader import leader_states
from dpafsa.scenario import build_problem, run_rng, trial_rngs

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


class _Bound:
    """A compiled stage bound to one batch's argument types, typed at its first call.

    A batch always passes the same buffers and structures (the typed lists change
    items, never types), so the overload is looked up once and called directly:
    typing the nested structures costs more than the stage itself at N = 8.
    """

    def __init__(self, dispatcher) -> None:
        self.dispatcher = dispatcher
        self.entry = None

    def __call__(self, *args):
        if self.entry is None:
            sig = tuple(typeof(a) for a in args)
            self.dispatcher.compile(sig)
            self.entry = self.dispatcher.get_overload(sig)
        return self.entry(*args)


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

    Every world must be :meth:`reset` (to a trial) before it is stepped.

    Raises
    ------
    ValueError : a scenario the compiled multi-world step cannot fly (the
        centralized safety filter, a plug-in field without compiled parameters),
        named in one line.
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
        probe, rng = self._problem(0)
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
        ctrl = FormationController(probe, rng=rng)
        self.control = ctrl.control  # scalars of the scenario: the same in every world
        p, v, alive = np.zeros((w, n, 3)), np.zeros((w, n, 3)), np.zeros((w, n), np.bool_)
        mission = _mission(probe)
        sens = structures.sensing(probe, rng)

        def filled(item):
            out = List()
            for _ in range(w):
                out.append(item)
            return out

        vehicles = List()
        for i in range(w):
            vehicles.append(VehicleState(p[i], v[i], alive[i]))
        self.worlds = _k.Worlds(
            np.zeros(w, np.int64), p, v, alive, vehicles, filled(mission),
            filled(ctrl.formation), filled(ctrl.allocation), filled(ctrl.field),
            filled(ctrl.escape_memory), filled(ctrl.filter), filled(sens), filled(ctrl.plan),
        )  # fmt: skip
        self.controllers: list[FormationController | None] = [None] * w
        self.problems: list = [None] * w
        # Python-side references of list items read in Python (a typed list's getitem
        # from Python costs tens of microseconds)
        self.missions: list = [mission] * w
        self.sensings: list = [sens] * w
        self.trial = np.full(w, -1, np.int64)  # -1: the nominal scenario (or not reset)
        self._ready = np.zeros(w, np.bool_)
        self._synced: list[tuple | None] = [None] * w
        d = self.layout.size
        self.buffers = _k.Buffers(
            np.zeros((w, n, 3)), np.zeros((w, n, 3)), np.zeros((w, n, 3)),
            np.zeros((w, n, d), np.float32), np.zeros((w, n)), np.zeros((w, n), np.bool_),
            np.ones(w, np.bool_), np.full(w, np.inf), np.zeros(w, np.bool_),
            np.zeros(w, np.int64), np.zeros(w, np.bool_), np.zeros(w, np.bool_),
        )  # fmt: skip
        self.spec = _k.Spec(
            self.mode, self.layout.k_neighbours, self.layout.m_obstacle_points,
            self.reward_params, self.terminate_on_collision,
        )  # fmt: skip
        self.alloc_times_s: list[list[float]] = [[] for _ in range(w)]
        self.alloc_status: list[dict[str, int]] = [{} for _ in range(w)]
        self._all = np.ones(w, np.bool_)
        self._all_ready = False  # every world reset at least once
        self._action = np.zeros((w, n, 3))  # the step's clipped actions [m/s^2]
        self._capacity = (0, 0)  # (slots, obstacles) the work arrays hold
        self.scratch = None
        self._fit_scratch(ctrl.formation.slots.shape[0], ctrl.field.geom.shape[0])
        self._prepare_stage = _Bound(_k.prepare_worlds)
        self._step_stage = _Bound(_k.step_worlds)
        self._observe_stage = _Bound(_k.observe_worlds)

    @property
    def obs(self) -> np.ndarray:
        """(W, N, D) float32 observations of the last step (the buffer: copy to keep)."""
        return self.buffers.obs

    @property
    def reward(self) -> np.ndarray:
        """(W, N) rewards of the last step."""
        return self.buffers.reward

    @property
    def contact(self) -> np.ndarray:
        """(W, N) contacts at the last step."""
        return self.buffers.contact

    @property
    def finite(self) -> np.ndarray:
        """(W,) the state of each world is finite."""
        return self.buffers.finite

    @property
    def u_law(self) -> np.ndarray:
        """(W, N, 3) the method's input at the last step [m/s^2]."""
        return self.buffers.u_law

    @property
    def u_cmd(self) -> np.ndarray:
        """(W, N, 3) the input after the actions and the safety filter [m/s^2]."""
        return self.buffers.u_cmd

    @property
    def u_applied(self) -> np.ndarray:
        """(W, N, 3) the input Eq. 1 applied at the last step [m/s^2]."""
        return self.buffers.u_applied

    # ------------------------------------------------------------------ worlds
    def _fit_scratch(self, n_slots: int, n_geo: int) -> None:
        """Work arrays that hold ``n_slots`` slots and ``n_geo`` obstacles (made again,
        larger, only when a world brings more than the last ones hold)."""
        have_s, have_g = self._capacity
        if self.scratch is not None and n_slots <= have_s and n_geo <= have_g:
            return
        need = (max(n_slots, have_s), max(n_geo, have_g))
        near = max(self.layout.k_neighbours, self.layout.m_obstacle_points)
        self.scratch = _k.scratch(self.n_vehicles, need[0], need[1], near)
        self._capacity = need

    def _problem(self, trial: int):
        scen_rng, sim_rng = trial_rngs(self.seed, int(trial))
        problem = build_problem(self.config, method=self.method, field=self.field, rng=scen_rng)
        return problem, sim_rng

    def reset(self, worlds: np.ndarray, trials: np.ndarray) -> StepResult:
        """Reset ``worlds`` (indices) to Monte Carlo trials ``trials``; others are untouched."""
        worlds = np.asarray(worlds, dtype=np.int64).reshape(-1)
        trials = np.asarray(trials, dtype=np.int64).reshape(-1)
        for w, k in zip(worlds.tolist(), trials.tolist(), strict=True):
            self._reset_world(w, k)
        todo = np.zeros(self.n_worlds, np.bool_)
        todo[worlds] = True
        self.u_applied[todo] = 0.0
        self._prepare_stage(todo, self.worlds, self.control, self.spec, self.buffers, self.scratch)
        self._allocations()
        return self._result(todo)

    def reset_nominal(self, w: int) -> StepResult:
        """Reset world w to the nominal scenario (``dpafsa run`` without ``--trial``: no
        randomisation, the run's generator from ``SeedSequence(seed)``)."""
        problem = build_problem(self.config, method=self.method, field=self.field, rng=None)
        self._load_world(w, problem, run_rng(self.seed), -1)
        todo = np.zeros(self.n_worlds, np.bool_)
        todo[w] = True
        self.u_applied[todo] = 0.0
        self._prepare_stage(todo, self.worlds, self.control, self.spec, self.buffers, self.scratch)
        self._allocations()
        return self._result(todo)

    def _reset_world(self, w: int, trial: int) -> None:
        """World w at the start of Monte Carlo trial ``trial`` (as ``simulate`` builds it)."""
        if trial < 0:
            raise ValueError(f"trial: must be an integer >= 0, got {trial}")
        problem, sim_rng = self._problem(trial)
        self._load_world(w, problem, sim_rng, trial)

    def _load_world(self, w: int, problem, sim_rng, trial: int) -> None:
        if problem.n_vehicles != self.n_vehicles or problem.n_steps != self.n_steps:
            raise ValueError("scenario: every world of a batch needs the same N and t_end")
        ctrl = FormationController(problem, rng=sim_rng)
        wo = self.worlds
        wo.k[w] = 0
        wo.p[w] = problem.p0
        wo.v[w] = problem.v0
        wo.alive[w] = True
        self.missions[w] = wo.missions[w] = _mission(problem)
        wo.fields[w] = ctrl.field
        self._fit_scratch(ctrl.formation.slots.shape[0], ctrl.field.geom.shape[0])
        wo.escapes[w] = ctrl.escape_memory
        wo.filters[w] = ctrl.filter
        sens = structures.sensing(problem, sim_rng)  # after the controller, as simulate draws
        self.sensings[w] = wo.sensings[w] = sens
        self.controllers[w] = ctrl
        self.problems[w] = problem
        self.trial[w] = trial
        self._ready[w] = True
        self._all_ready = bool(self._ready.all())
        self.alloc_times_s[w] = []
        self.alloc_status[w] = {}
        self._synced[w] = None
        self._sync(w)
        self._to_kernel(w)

    def _sync(self, w: int) -> None:
        """World w's lists take its controller's current slot set, allocation state and plan
        (when new: a typed list's item is set from Python at about 0.1 ms)."""
        ctrl = self.controllers[w]
        now = (ctrl.formation, ctrl.allocation, ctrl.plan)
        last = self._synced[w]
        if last is None or any(a is not b for a, b in zip(last, now, strict=True)):
            self._fit_scratch(ctrl.formation.slots.shape[0], ctrl.field.geom.shape[0])
            self.worlds.formations[w] = ctrl.formation
            self.worlds.allocations[w] = ctrl.allocation
            self.worlds.plans[w] = ctrl.plan
            self._synced[w] = now  # held: compared by identity

    def _to_kernel(self, w: int) -> None:
        """World w's allocation memory and generator state into its ``AllocationState``
        (the kernel allocates and draws from there until Python needs the generator)."""
        ctrl = self.controllers[w]
        alloc = ctrl.allocation
        alloc.next_alloc_s[0] = ctrl._next_alloc_s
        alloc.has_allocated[0] = ctrl._has_allocated
        if alloc.on:
            alloc.rng_state[:] = export_state(ctrl.rng)
        self.buffers.next_change_s[w] = ctrl.next_change_s()

    def _from_kernel(self, w: int) -> None:
        """The kernel's allocation memory and generator state back into world w's
        controller (before Python allocates or draws); counts the kernel's events."""
        ctrl = self.controllers[w]
        alloc = ctrl.allocation
        ctrl._next_alloc_s = float(alloc.next_alloc_s[0])
        ctrl._has_allocated = bool(alloc.has_allocated[0])
        if alloc.on:
            import_state(ctrl.rng, alloc.rng_state)
        self._count_kernel_events(w)

    def _count_kernel_events(self, w: int) -> None:
        alloc = self.controllers[w].allocation
        n = int(alloc.n_events[0])
        if n:  # as simulate counts them: status ok, not timed
            self.alloc_times_s[w].extend([np.nan] * n)
            self.alloc_status[w]["ok"] = self.alloc_status[w].get("ok", 0) + n
            alloc.n_events[0] = 0

    def allocation_counts(self, w: int) -> tuple[np.ndarray, dict[str, int]]:
        """World w's allocation wall times (NaN: run in the kernel) and status counts."""
        self._count_kernel_events(w)
        return np.asarray(self.alloc_times_s[w]), dict(self.alloc_status[w])

    # ------------------------------------------------------------------ the step
    def step(
        self, action: np.ndarray, todo: np.ndarray | None = None, *, scale: float = 1.0
    ) -> StepResult:
        """One control step of the worlds in ``todo`` (all by default) with ``action`` (W, N, 3).

        ``action * scale`` [m/s^2] (``scale``: e.g. a_max for actions in units of
        a_max): the residual added to the method's input, or the whole input
        (``env.action``); each component is clipped to +-a_max and each vehicle's
        input to |u| <= a_max.  The actions of worlds outside ``todo`` are ignored.
        """
        w = self.n_worlds
        if todo is None:
            todo = self._all
        else:
            todo = np.ascontiguousarray(todo, dtype=np.bool_)
            if todo.shape != (w,):
                raise ValueError(f"todo: expected shape ({w},), got {todo.shape}")
        if not self._all_ready and not np.all(self._ready[todo]):
            raise ValueError("step: reset every world before stepping it")
        a = np.asarray(action, dtype=np.float64)  # (no copy when it is already)
        if a.shape != (w, self.n_vehicles, 3):
            raise ValueError(f"action: expected shape ({w}, {self.n_vehicles}, 3), got {a.shape}")
        buf_a = self._action
        np.multiply(a, scale, out=buf_a)
        np.minimum(buf_a, self.a_max_mps2, out=buf_a)
        np.maximum(buf_a, -self.a_max_mps2, out=buf_a)  # NaN stays NaN
        if not np.isfinite(buf_a).all() and not np.isfinite(buf_a[todo]).all():
            raise ValueError("action: must be finite")
        a = buf_a
        wo, buf = self.worlds, self.buffers
        pending = self._step_stage(todo, wo, self.control, self.spec, a, buf, self.scratch)
        while pending:  # escape proposals: each world's numbers from its own generator
            again = buf.n_due > 0
            for w in np.flatnonzero(again):
                self._from_kernel(w)
                self.controllers[w].escape_draws(int(buf.n_due[w]))
                self._to_kernel(w)
            pending = self._step_stage(again, wo, self.control, self.spec, a, buf, self.scratch)
        self._allocations()
        return self._result(todo)

    def _allocations(self) -> None:
        """The allocations due (Python, per world that has one), then their observations."""
        due = self.buffers.due
        if not due.any():
            return
        for w in np.flatnonzero(due):
            self._allocate(int(w))
        self._observe_stage(
            due.copy(), self.worlds, self.control, self.spec, self.buffers, self.scratch
        )

    def _allocate(self, w: int) -> None:
        """``simulate``'s allocation event of world w (slot-set change, allocator call)."""
        ctrl, wo = self.controllers[w], self.worlds
        k = int(wo.k[w])
        t = k * self.dt_s
        self._from_kernel(w)
        ctrl.apply_due_changes(t)
        pa, va = self.seen_state(w)
        mis = self.missions[w]
        res, elapsed = ctrl._allocate(t, pa, va, mis.fail_t_s > t, mis.leader_p[k], mis.leader_v[k])
        self._sync(w)
        self._to_kernel(w)
        self.alloc_times_s[w].append(elapsed)
        key = str(res.status)
        self.alloc_status[w][key] = self.alloc_status[w].get(key, 0) + 1

    def seen_state(self, w: int) -> tuple[np.ndarray, np.ndarray]:
        """What world w's controllers see at its current step: positions and velocities
        (N, 3), the held measurement (copies) with sensing, else the true state."""
        sens = self.sensings[w]
        if sens.on:
            return sens.held[:, :3].copy(), sens.held[:, 3:].copy()
        return self.worlds.p[w], self.worlds.v[w]

    def _result(self, todo: np.ndarray) -> StepResult:
        buf = self.buffers
        return StepResult(
            buf.obs, buf.reward, buf.contact, self.worlds.alive, buf.terminated & todo,
            buf.truncated & todo,
        )  # fmt: skip

    def observe(self, todo: np.ndarray | None = None) -> StepResult:
        """Recompute the observations of the worlds in ``todo`` (after editing a state)."""
        todo = self._all if todo is None else np.ascontiguousarray(todo, dtype=np.bool_)
        self._observe_stage(todo, self.worlds, self.control, self.spec, self.buffers, self.scratch)
        return self._result(todo)

    def slot_numbers(self, w: int) -> np.ndarray:
        """World w's slots in the numbering of ``Problem.all_slots`` (-1: none or dead)."""
        return self.controllers[w].global_slot_of(self.worlds.alive[w])

    def slots(self, w: int) -> np.ndarray:
        """World w's current slot set (S, 3) [m]."""
        return self.worlds.formations[w].slots


_NO_RECORDING = structures.recording(0, 1, 0)


def _mission(problem) -> Mission:
    steps, dt = problem.n_steps, problem.dt_s
    lp, lv = leader_states(problem.leader, np.arange(steps + 1) * dt)
    n = problem.n_vehicles
    fail_t = problem.fail_time_s if problem.fail_time_s is not None else np.full(n, np.inf)
    return Mission(
        int(steps),
        np.array(fail_t, dtype=np.float64, order="C"),
        np.ascontiguousarray(lp, dtype=np.float64),
        np.ascontiguousarray(lv, dtype=np.float64),
        _NO_RECORDING,  # the environments record nothing in the kernel
    )


def _check_supported(problem) -> None:
    safety = getattr(problem, "safety", None)
    if safety is not None and safety.mode != "decentralized":
        raise ValueError(
            "safety.filter: dpafsa.envs flies the compiled stages; allowed: none, decentralized "
            f"(got {safety.mode})"
        )
    kp = getattr(problem.field, "_kernel_params", None)
    if not callable(kp) or kp() is None:
        raise ValueError("field: dpafsa.envs needs a field with compiled parameters")
