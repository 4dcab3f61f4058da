"""Trajectory -> numbers: the metrics of Sec. 4.1 / Table 5 of the DPAF-SA paper and diagnostics.

Core module: numpy and scipy only. Only *alive* vehicles (``traj.alive``)
count anywhere. Undefined values are ``None`` in :class:`Metrics` and in its
dictionaries (never NaN or inf), so ``json.dumps(m.to_dict(), allow_nan=False)``
works.

Definitions
-----------
Formation error (vs. the leader-relative slot tracked by Eq. 8)::

    e_i(t) = |p_i(t) - (leader_p(t) + slots[slot_of_i(t)])|
    E(t)   = sqrt(mean_{i alive at t} e_i(t)^2)

==========================  ===================================================================
key                         meaning
==========================  ===================================================================
``status``                  ``"collision"`` if any contact, else ``"not-converged"`` if E(t)
                            never reached eps, else ``"ok"`` (:class:`dpafsa.types.Status`)
``eps_m``                   convergence threshold eps [m] (input, default 1.0)
``r_o_m``                   UAV radius r_o [m] (input)
``d_min_threshold_m``       required safety distance d_min [m] (input ``d_min_m``)
``n_samples, n_uav``        T and N of the trajectory
``t_conv_s``                T_Conv: first sample time with E(t) <= eps; None if never
``t_settle_s``              T_Settle: first sample of the final run of samples with
                            E(t) <= eps; None if the last sample is above eps
``f_rmse_m``                F_RMSE: sqrt(mean of e_i(t)^2 over alive UAVs and samples
                            t >= T_Conv); None if not converged
``final_error_m``           E at the last sample; None if nobody is alive
``d_min_m``                 D_Min = min(D_Min_uav, D_Min_obs) over the defined ones
``d_min_uav_m``             D_Min_uav: min over samples and alive pairs of centre distance;
                            None if there are never two alive UAVs
``d_min_obs_m``             D_Min_obs: min over samples and alive UAVs of the signed
                            centre-to-surface obstacle distance; None without obstacles
``collided``                any contact event
``collisions``              ``collisions_uav + collisions_obs``
``collisions_uav``          number of (sample, pair) with centre distance < 2 r_o
``collisions_obs``          number of (sample, uav, obstacle) with surface distance < r_o
``d_min_violations_uav``    number of samples where some pair is closer than d_min
``d_min_violations_obs``    number of samples where some UAV is closer than d_min to an obstacle
``switches``                number of (t, i), i alive at t-1 and t, with slot_of changing
``switches_per_uav``        (N,) list, the same per UAV
``switch_rate_per_uav_min``  switches per vehicle per minute alive (:mod:`.consistency`)
``chatter``                 switches undone within 2 s (the vehicle is back in the slot it left)
``time_reassigned_s``       mean over UAVs of the time spent in a slot other than its first
``alloc_regret_mean_m``     mean over (up to 200) samples of J(slot_of) - min J, Eq. 4 on the true
                            positions [m]; ``alloc_regret_max_m`` the max; None above 250 UAVs
``path_length_per_uav_m``  (N,) list, sum of |p_i(t) - p_i(t-1)| over steps alive at both ends
``path_length_mean_m``      mean over UAVs of the above; ``path_length_total_m`` the sum
``effort_per_uav_m2ps3``    (N,) list, sum over alive samples of |u_i|^2 dt_k [m^2/s^3], with
                            dt_k = t_{k+1} - t_k (zero-order hold; last sample reuses the last step)
``effort_m2ps3``            sum over UAVs of the above
``n_alloc_calls``           length of ``alloc_times_s`` (0 if not given)
``alloc_ms_median``         median allocation time per timed call [ms]; None without timed calls
                            (a built-in allocator runs inside the compiled loop, untimed: NaN)
``alloc_ms_p99``            99th percentile (linear interpolation) of the same [ms]
==========================  ===================================================================

:meth:`Metrics.summary_row` returns the scalar subset ``SUMMARY_KEYS``:
``f_rmse_m, d_min_m, d_min_uav_m, d_min_obs_m, t_conv_s, t_settle_s, collisions,
switches, switch_rate_per_uav_min, chatter, time_reassigned_s, alloc_regret_mean_m,
effort_m2ps3, path_length_mean_m, alloc_ms_median, alloc_ms_p99``.

All distances are taken at the samples only (no interpolation between them).
"""

from dpafsa.metrics.consistency import (
    ConsistencyMetrics,
    allocation_regret,
    chatter_count,
    consistency_metrics,
    sample_epochs,
    slot_sets_of,
    switch_events,
)
from dpafsa.metrics.formation import (
    check_trajectory,
    convergence_indices,
    convergence_times,
    formation_error,
    formation_error_vectors,
    rms_error,
    slot_error_vectors,
)
from dpafsa.metrics.run import SUMMARY_KEYS, Metrics, compute_metrics, compute_metrics_with_error
from dpafsa.metrics.safety import (
    SeparationSeries,
    count_obstacles,
    obstacle_separation,
    uav_separation,
)

__all__ = [
    "SUMMARY_KEYS",
    "ConsistencyMetrics",
    "allocation_regret",
    "chatter_count",
    "consistency_metrics",
    "sample_epochs",
    "slot_sets_of",
    "switch_events",
    "Metrics",
    "SeparationSeries",
    "check_trajectory",
    "compute_metrics",
    "compute_metrics_with_error",
    "convergence_indices",
    "convergence_times",
    "count_obstacles",
    "formation_error",
    "formation_error_vectors",
    "rms_error",
    "slot_error_vectors",
    "obstacle_separation",
    "uav_separation",
]
