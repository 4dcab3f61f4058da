"""Plot a run from its run.mcap alone: the vehicles' paths (/tf) and E(t) (/swarm/series).

    python examples/plot_mcap.py RUN_DIR/run.mcap [--out FIGURE.png]

What a Foxglove 3-D panel and Plot panel show, read back with the reference
``mcap`` reader (``mcap-protobuf-support`` decodes the Foxglove protobuf
schemas; the JSON channels need no decoder).  Nothing here reads
trajectory.npz: the figure is made from the MCAP file's messages.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def read_mcap(path: Path) -> dict:
    """Times [s], frame positions {frame: (T, 3)} from /tf and E(t) [m] from /swarm/series."""
    paths: dict[str, list] = {}
    t_tf: list[float] = []
    t_e, e = [], []
    with path.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, _, message, tfs in reader.iter_decoded_messages(topics=["/tf"]):
            t_tf.append(message.log_time * 1e-9)
            for tf in tfs.transforms:
                v = tf.translation
                paths.setdefault(tf.child_frame_id, []).append((v.x, v.y, v.z))
    with path.open("rb") as fh:  # JSON channels: json.loads of the raw message
        for _, _, message in make_reader(fh).iter_messages(topics=["/swarm/series"]):
            doc = json.loads(message.data)
            t_e.append(message.log_time * 1e-9)
            e.append(np.nan if doc["E_m"] is None else doc["E_m"])
    return {
        "t": np.asarray(t_tf),
        "paths": {k: np.asarray(v) for k, v in paths.items()},
        "t_e": np.asarray(t_e),
        "E": np.asarray(e, dtype=float),
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mcap", type=Path)
    ap.add_argument("--out", type=Path, default=None, help="figure (default: beside the file)")
    args = ap.parse_args(argv)
    if not args.mcap.is_file():
        ap.error(f"{args.mcap}: no such file (write one with dpafsa run ... --mcap)")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run = read_mcap(args.mcap)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2))
    for name, xyz in sorted(run["paths"].items()):
        style = {"color": "k", "lw": 2.0, "ls": "--"} if name == "leader" else {"lw": 1.0}
        ax.plot(xyz[:, 0], xyz[:, 1], label=name, **style)
    ax.set_xlabel("x (east) [m]")
    ax.set_ylabel("y (north) [m]")
    ax.set_title("/tf: the leader and the vehicles")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=7, ncol=2)
    bx.plot(run["t_e"], run["E"])
    bx.set_xlabel("t [s]")
    bx.set_ylabel("E(t) [m]")
    bx.set_title("/swarm/series: E_m")
    bx.grid(alpha=0.3)
    fig.suptitle(
        f"{args.mcap.parent.name}/{args.mcap.name} ({len(run['t'])} /tf messages)", fontsize=9
    )
    fig.tight_layout()
    out = args.out or args.mcap.with_suffix(".png")
    fig.savefig(out, dpi=110)
    plt.close(fig)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
