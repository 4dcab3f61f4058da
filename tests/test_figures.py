"""The figure functions write non-empty PNGs and close their figures."""

from __future__ import annotations

import numpy as np
import pytest

from dpafsa.metrics import formation_error
from dpafsa.types import Trajectory
from dpafsa.viz.figures import plot_boxplots, plot_error_overlay, save_run_figures

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


class FakeObstacles:
    """Geometry attributes of dpafsa.fields.ObstacleSet: one obstacle of each kind."""

    spheres_c = np.array([[20.0, 20.0, 10.0]])
    spheres_r = np.array([4.0])
    cyl_c = np.array([[40.0, 45.0]])
    cyl_r = np.array([3.0])
    cyl_z0 = np.array([0.0])
    cyl_z1 = np.array([np.inf])  # unbounded above: clipped to the flown heights
    box_lo = np.array([[60.0, 55.0, 0.0]])
    box_hi = np.array([[66.0, 62.0, 15.0]])

    def __len__(self) -> int:
        return 3


def small_traj(n=4, n_t=60):
    t = np.linspace(0.0, 30.0, n_t)
    leader = np.outer(t, [3.0, 3.0, 0.0]) + [0.0, 0.0, 10.0]
    ang = 2 * np.pi * np.arange(n) / n
    slots = 10.0 * np.stack([np.cos(ang), np.sin(ang), np.zeros(n)], axis=1)
    start = np.random.default_rng(1).uniform(-30.0, 30.0, size=(n, 3))
    decay = np.exp(-t / 5.0)[:, None, None]
    p = leader[:, None, :] + slots[None] + decay * (start - slots)[None]
    alive = np.ones((n_t, n), dtype=bool)
    alive[n_t // 2 :, -1] = False
    slot_of = np.where(alive, np.arange(n), -1)
    return Trajectory(
        t=t,
        p=p,
        v=np.gradient(p, t, axis=0),
        u=np.zeros_like(p),
        leader_p=leader,
        leader_v=np.tile([3.0, 3.0, 0.0], (n_t, 1)),
        slot_of=slot_of,
        slots=slots,
        alive=alive,
    )


def assert_png(path):
    assert path.is_file()
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    assert len(data) > 5_000


def test_save_run_figures_writes_three_pngs(tmp_path):
    import matplotlib.pyplot as plt

    out = tmp_path / "run" / "figs"
    paths = save_run_figures(
        small_traj(), out, obstacles=FakeObstacles(), title="test run", eps_m=1.0
    )
    assert [p.name for p in paths] == [
        "trajectories_3d.png",
        "formation_error.png",
        "axis_errors.png",
    ]
    for p in paths:
        assert p.parent == out
        assert_png(p)
    assert plt.get_fignums() == []


def test_save_run_figures_without_obstacles_and_many_uavs(tmp_path):
    paths = save_run_figures(small_traj(n=30, n_t=20), tmp_path)
    for p in paths:
        assert_png(p)


def test_save_run_figures_with_partial_geometry(tmp_path):
    class OnlySphere:
        spheres_c = np.array([[5.0, 5.0, 10.0]])
        spheres_r = np.array([2.0])

    for p in save_run_figures(small_traj(), tmp_path, obstacles=OnlySphere()):
        assert_png(p)


def test_plot_error_overlay(tmp_path):
    import matplotlib.pyplot as plt

    traj = small_traj()
    _, big_e = formation_error(traj)
    curves = {"dpaf-sa": (traj.t, big_e), "hungarian-dp": (traj.t[:40], 1.5 * big_e[:40])}
    path = plot_error_overlay(curves, tmp_path / "cmp" / "error_overlay.png", eps_m=1.0)
    assert path == tmp_path / "cmp" / "error_overlay.png"
    assert_png(path)
    assert plt.get_fignums() == []
    with pytest.raises(ValueError, match="hungarian"):
        plot_error_overlay({"hungarian": (traj.t, big_e[:5])}, tmp_path / "bad.png")


def test_plot_boxplots(tmp_path):
    import matplotlib.pyplot as plt

    rng = np.random.default_rng(0)
    rows = {
        "dpaf-sa": {
            "f_rmse_m": list(rng.normal(0.8, 0.2, 30)),
            "d_min_m": list(rng.normal(3.1, 0.6, 30)),
            "t_conv_s": list(rng.normal(39.8, 1.3, 30)),
        },
        "hungarian-dp": {
            "f_rmse_m": list(rng.normal(1.5, 0.5, 30)),
            "d_min_m": list(rng.normal(2.3, 0.8, 30)),
            "t_conv_s": [None] * 5 + list(rng.normal(37.7, 1.7, 25)),
        },
        "milp": {"f_rmse_m": [None] * 30, "d_min_m": [float("nan"), 2.0], "t_conv_s": []},
    }
    path = plot_boxplots(rows, tmp_path / "boxplots.png", title="30 trials")
    assert_png(path)
    assert plt.get_fignums() == []
