"""Train a shared linear policy with evolution strategies and plot the learning curve.

    python examples/learn_policy.py [--updates 60] [--out DIR] [--quick]

No deep-learning library: ``dpafsa.envs.es`` (antithetic ES over the vectorised
environment, 2 x pairs worlds per update, all from the same Monte Carlo trial).
The task (paper-open, 8 s at dt = 0.1 s, full actions, the static allocation):
the vehicles start coasting and the policy must learn to fly them to their
slots, a formation-keeping law learnt from scratch.  The policy is saved as
``policy.npz``; the script prints the held-out returns of the zero and the
learnt policy and the command that compares the policy with a method on the
same trials (``dpafsa compare ... --methods static,policy:DIR/policy.npz``).
Stable-Baselines3 or any Gymnasium/PettingZoo library can train on
``dpafsa.envs.FormationEnv`` / ``FormationParallelEnv`` the same way (not used
here: it needs PyTorch).  ``--quick``: 8 updates of 4 s flights (smoke test).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from dpafsa.envs import WorldBatch, save_linear_policy
from dpafsa.envs.es import episode_returns, evolve_linear_policy
from dpafsa.scenario import load_scenario


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--updates", type=int, default=60)
    ap.add_argument("--out", type=Path, default=Path("runs/example-learn"))
    ap.add_argument("--quick", action="store_true", help="8 updates, 4 s flights (smoke test)")
    args = ap.parse_args(argv)
    t_end, updates = (4.0, 8) if args.quick else (8.0, args.updates)
    overrides = [
        f"sim.t_end_s={t_end}",
        "sim.dt_s=0.1",
        "run.method=static",
        "env.action=full",
        "env.observation.k_neighbours=0",  # 30 parameters: own error, velocity, slot
        "env.observation.m_obstacle_points=0",
    ]
    cfg = load_scenario("paper-open", overrides=overrides)
    res = evolve_linear_policy(cfg, updates=updates, pairs=4, sigma=0.02, learning_rate=0.001)
    args.out.mkdir(parents=True, exist_ok=True)
    path = save_linear_policy(args.out / "policy.npz", res.policy)

    held_out = np.arange(100, 108)  # trials never trained on
    batch = WorldBatch(cfg, n_worlds=len(held_out))
    theta = np.concatenate([res.policy.weights.ravel(), res.policy.bias])
    learnt = episode_returns(batch, np.tile(theta, (len(held_out), 1)), held_out)
    zero = episode_returns(batch, np.zeros((len(held_out), theta.size)), held_out)
    print(f"held-out return: zero policy {zero.mean():.1f}, learnt {learnt.mean():.1f}")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.plot(np.arange(1, updates + 1), res.returns, marker=".", label="training (mean of 8 worlds)")
    ax.axhline(zero.mean(), color="grey", ls="--", label="zero policy, held-out trials")
    ax.axhline(learnt.mean(), color="C2", ls=":", label="learnt policy, held-out trials")
    ax.set_xlabel("ES update")
    ax.set_ylabel("episode return")
    ax.set_title("paper-open, full actions, linear policy")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(args.out / "learning_curve.png", dpi=120)
    plt.close(fig)
    print(f"wrote {path} and {args.out / 'learning_curve.png'}")
    sets = " ".join(f"--set {o}" for o in overrides[:2])
    print(f"compare: dpafsa compare paper-open --methods static,policy:{path} --trials 8 {sets}")


if __name__ == "__main__":
    main()
