"""Link impairments of the simulated autopilots: latency, jitter, loss, duplication,
reordering and link-down windows, in vehicle time, and the options that set them.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class FaultSpec:
    """Impairments of one link, in the simulator's (vehicle) time.

    latency_s : one-way delay added to every datagram [s].
    jitter_s : standard deviation of a half-normal extra delay [s].
    loss : probability that a datagram is lost.
    duplicate : probability that a datagram is delivered twice.
    reorder : probability that a datagram is held back by ``reorder_delay_s``
        so that later ones overtake it.
    drop_at_s, restore_at_s : the link is down (everything lost) for
        ``drop_at_s <= t < restore_at_s`` (``restore_at_s=None``: for good).
    """

    latency_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_delay_s: float = 0.03
    drop_at_s: float | None = None
    restore_at_s: float | None = None

    def __post_init__(self) -> None:
        for name in ("latency_s", "jitter_s", "reorder_delay_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and 0.0 <= v <= 10.0):
                raise ValueError(f"{name} must be in [0, 10] s, got {v}")
        for name in ("loss", "duplicate", "reorder"):
            v = getattr(self, name)
            if not (np.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f"{name} must be a probability in [0, 1], got {v}")
        if self.drop_at_s is not None and not (np.isfinite(self.drop_at_s) and self.drop_at_s >= 0):
            raise ValueError(f"drop_at_s must be >= 0, got {self.drop_at_s}")
        if self.restore_at_s is not None:
            if self.drop_at_s is None or not self.restore_at_s > self.drop_at_s:
                raise ValueError("restore_at_s needs drop_at_s and must be later than it")

    @property
    def active(self) -> bool:
        return bool(
            self.latency_s
            or self.jitter_s
            or self.loss
            or self.duplicate
            or self.reorder
            or self.drop_at_s is not None
        )

    def down(self, t_s: float) -> bool:
        if self.drop_at_s is None or t_s < self.drop_at_s:
            return False
        return self.restore_at_s is None or t_s < self.restore_at_s

    def with_updates(self, **kw: float | None) -> FaultSpec:
        return replace(self, **kw)


_FAULT_KEYS = {
    "latency": ("latency_s", 1e-3),
    "latency_ms": ("latency_s", 1e-3),
    "jitter": ("jitter_s", 1e-3),
    "jitter_ms": ("jitter_s", 1e-3),
    "loss": ("loss", 1.0),
    "dup": ("duplicate", 1.0),
    "duplicate": ("duplicate", 1.0),
    "reorder": ("reorder", 1.0),
    "drop_at": ("drop_at_s", 1.0),
    "restore_at": ("restore_at_s", 1.0),
}


def parse_link_fault(text: str, base: FaultSpec, n: int) -> tuple[int, FaultSpec]:
    """Parse ``I:key=val,...`` (``latency``/``jitter`` in ms, probabilities, ``drop_at`` in s)."""
    idx_s, sep, body = text.partition(":")
    try:
        idx = int(idx_s)
    except ValueError:
        raise ValueError(
            f"link fault {text!r} must start with a vehicle index, e.g. '2:loss=0.3'"
        ) from None
    if not sep or not (0 <= idx < n):
        raise ValueError(f"link fault {text!r}: vehicle index must be in 0..{n - 1}")
    kw: dict[str, float] = {}
    for item in body.split(","):
        if not item.strip():
            continue
        k, eq, v = item.partition("=")
        k = k.strip().replace("-", "_")
        if not eq or k not in _FAULT_KEYS:
            raise ValueError(
                f"link fault {text!r}: unknown key {k!r}; known: {', '.join(sorted(_FAULT_KEYS))}"
            )
        field, scale = _FAULT_KEYS[k]
        try:
            kw[field] = float(v) * scale
        except ValueError:
            raise ValueError(f"link fault {text!r}: value of {k!r} is not a number") from None
    return idx, base.with_updates(**kw)


def parse_at(text: str, n: int, what: str) -> tuple[int, float, float | None]:
    """Parse ``I@T`` or ``I@T:T_END`` (vehicle index, times in vehicle seconds)."""
    idx_s, sep, times = text.partition("@")
    try:
        idx = int(idx_s)
        t0_s, _, t1_s = times.partition(":")
        t0 = float(t0_s)
        t1 = float(t1_s) if t1_s else None
    except ValueError:
        raise ValueError(f"{what} {text!r} must look like 'I@T' or 'I@T:T_END'") from None
    if not sep or not (0 <= idx < n):
        raise ValueError(f"{what} {text!r}: vehicle index must be in 0..{n - 1}")
    if not (np.isfinite(t0) and t0 >= 0) or (t1 is not None and not t1 > t0):
        raise ValueError(f"{what} {text!r}: times must satisfy 0 <= T < T_END")
    return idx, t0, t1


class FaultyChannel:
    """Delay line with loss, duplication, reordering and link-down windows.

    Time is whatever clock the caller passes (the simulator's vehicle time),
    so the impairments scale with ``--speed`` like everything else.
    """

    def __init__(self, spec: FaultSpec, rng: np.random.Generator) -> None:
        self.spec = spec
        self.rng = rng
        self._heap: list[tuple[float, int, bytes]] = []
        self._seq = 0
        self.dropped = 0
        self.down_dropped = 0
        self.duplicated = 0
        self.reordered = 0

    def _delay(self) -> float:
        s = self.spec
        d = s.latency_s
        if s.jitter_s > 0:
            d += abs(float(self.rng.normal(0.0, s.jitter_s)))
        return d

    def submit(self, t_s: float, data: bytes) -> None:
        s = self.spec
        if s.down(t_s):
            self.down_dropped += 1
            return
        if s.loss > 0 and self.rng.random() < s.loss:
            self.dropped += 1
            return
        copies = 1
        if s.duplicate > 0 and self.rng.random() < s.duplicate:
            copies = 2
            self.duplicated += 1
        for _ in range(copies):
            d = self._delay()
            if s.reorder > 0 and self.rng.random() < s.reorder:
                d += s.reorder_delay_s
                self.reordered += 1
            heapq.heappush(self._heap, (t_s + d, self._seq, data))
            self._seq += 1

    def due(self, t_s: float) -> list[bytes]:
        out = []
        h = self._heap
        while h and h[0][0] <= t_s:
            out.append(heapq.heappop(h)[2])
        return out

    def next_due(self) -> float | None:
        return self._heap[0][0] if self._heap else None

    def pending(self) -> int:
        return len(self._heap)


def fault_specs(
    n: int,
    latency_ms: float,
    jitter_ms: float,
    loss: float,
    duplicate: float,
    reorder: float,
    link_fault: list[str],
    drop_link: list[str],
) -> tuple[FaultSpec, ...]:
    """One :class:`FaultSpec` per vehicle link from the fault options of ``hil sim``.

    A later ``--link-fault`` of a vehicle replaces its spec; ``--drop-link`` then
    sets the drop window.
    """
    for name, val in (("--loss", loss), ("--duplicate", duplicate), ("--reorder", reorder)):
        if not 0.0 <= val <= 1.0:
            raise ValueError(f"{name}: must be a probability in [0, 1], got {val}")
    for name, val in (("--latency-ms", latency_ms), ("--jitter-ms", jitter_ms)):
        if not 0.0 <= val <= 10_000.0:
            raise ValueError(f"{name}: must be in [0, 10000] ms, got {val}")
    base = FaultSpec(
        latency_s=latency_ms * 1e-3,
        jitter_s=jitter_ms * 1e-3,
        loss=loss,
        duplicate=duplicate,
        reorder=reorder,
    )
    specs = [base] * n
    for text in link_fault:
        i, spec = parse_link_fault(text, base, n)
        specs[i] = spec
    for text in drop_link:
        i, t0, t1 = parse_at(text, n, "--drop-link")
        specs[i] = specs[i].with_updates(drop_at_s=t0, restore_at_s=t1)
    return tuple(specs)
