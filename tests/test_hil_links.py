"""Connection strings and port layouts (hil.mavlink.ports), link faults (hil.autopilot.faults)."""

from __future__ import annotations

import numpy as np
import pytest

from dpafsa.hil.autopilot.faults import FaultSpec, FaultyChannel, parse_at, parse_link_fault
from dpafsa.hil.mavlink.ports import LinkSpec, autopilot_links, parse_connections


def test_px4_layout_default_and_custom_base() -> None:
    links = parse_connections(["px4"], 3)
    assert [s.url() for s in links] == [f"udpin://127.0.0.1:{14540 + i}" for i in range(3)]
    links = parse_connections("px4://127.0.0.2:24540", 2)
    assert links == [LinkSpec("udpin", "127.0.0.2", 24540), LinkSpec("udpin", "127.0.0.2", 24541)]


def test_ardupilot_layouts() -> None:
    assert [s.port for s in parse_connections("ardupilot", 3)] == [14550, 14560, 14570]
    tcp = parse_connections("ardupilot-tcp", 2)
    assert [(s.kind, s.port) for s in tcp] == [("tcp", 5760), ("tcp", 5770)]


def test_explicit_lists_comma_or_repeated_and_legacy_udp() -> None:
    a = parse_connections(["udpin://127.0.0.1:20000,udpout://127.0.0.1:20001"], 2)
    b = parse_connections(["udpin://127.0.0.1:20000", "udpout://127.0.0.1:20001"], 2)
    assert a == b and a[1].kind == "udpout"
    (legacy,) = parse_connections("udp://:14540", 1)  # MAVSDK < 2 / pymavlink meaning: listen
    assert legacy == LinkSpec("udpin", "0.0.0.0", 14540)
    (v6,) = parse_connections("tcp://[::1]:5760", 1)
    assert v6 == LinkSpec("tcp", "::1", 5760)


@pytest.mark.parametrize(
    ("urls", "n", "message"),
    [
        (["udpin://127.0.0.1:1"], 2, "1 connection strings given for 2 vehicles"),
        (["serial:///dev/ttyS0"], 1, "unknown scheme"),
        (["udpin://127.0.0.1:99999"], 1, "out of range"),
        (["udpin://127.0.0.1:abc"], 1, "bad port"),
        (["udpin://127.0.0.1"], 1, "needs a port"),
        (["127.0.0.1:14540"], 1, "expected a layout"),
        (["px4", "udpin://127.0.0.1:1"], 2, "cannot be combined"),
        (["px4://127.0.0.1:65530"], 8, "leaves 1..65535"),
    ],
)
def test_bad_connection_strings_one_line_errors(urls, n, message) -> None:
    with pytest.raises(ValueError, match=message) as exc:
        parse_connections(urls, n)
    assert "\n" not in str(exc.value)


def test_autopilot_side_pairs_with_companion_side() -> None:
    sim = autopilot_links("px4", 2, base_port=30000)
    assert sim[0] == (LinkSpec("udpin", "127.0.0.1", 30040), ("127.0.0.1", 30000))
    assert sim[1][1] == ("127.0.0.1", 30001)
    apm = autopilot_links("ardupilot", 2, base_port=30000)
    assert apm[1] == (LinkSpec("udpin", "127.0.0.1", 0), ("127.0.0.1", 30010))
    tcp = autopilot_links("ardupilot", 2, transport="tcp", base_port=30000)
    assert tcp[1] == (LinkSpec("tcpin", "127.0.0.1", 30010), None)
    with pytest.raises(ValueError, match="no TCP"):
        autopilot_links("px4", 1, transport="tcp")
    with pytest.raises(ValueError, match="unknown profile"):
        autopilot_links("inav", 1)


def _run_channel(
    spec: FaultSpec, n: int = 20000, seed: int = 1
) -> tuple[FaultyChannel, list[bytes]]:
    ch = FaultyChannel(spec, np.random.default_rng(seed))
    out = []
    for k in range(n):
        ch.submit(k * 0.001, k.to_bytes(4, "little"))
        out += ch.due(k * 0.001)
    out += ch.due(1e9)
    return ch, out


def test_loss_and_duplication_rates() -> None:
    ch, out = _run_channel(FaultSpec(loss=0.1, duplicate=0.05))
    assert abs(ch.dropped / 20000 - 0.1) < 0.01
    assert abs(ch.duplicated / 20000 - 0.9 * 0.05) < 0.006
    assert len(out) == 20000 - ch.dropped + ch.duplicated


def test_latency_jitter_and_reordering() -> None:
    ch = FaultyChannel(FaultSpec(latency_s=0.05), np.random.default_rng(0))
    ch.submit(1.0, b"x")
    assert ch.due(1.049) == [] and ch.due(1.0501) == [b"x"]
    _, out = _run_channel(
        FaultSpec(latency_s=0.01, jitter_s=0.002, reorder=0.1, reorder_delay_s=0.02)
    )
    seq = [int.from_bytes(b, "little") for b in out]
    assert sorted(seq) == list(range(20000))  # nothing lost
    assert sum(b < a for a, b in zip(seq, seq[1:], strict=False)) > 1000  # but reordered


def test_link_down_window_and_determinism() -> None:
    spec = FaultSpec(drop_at_s=5.0, restore_at_s=10.0)
    ch, out = _run_channel(spec)
    assert ch.down_dropped == 5000 and len(out) == 15000
    a = _run_channel(FaultSpec(loss=0.3, jitter_s=0.01), seed=7)[1]
    b = _run_channel(FaultSpec(loss=0.3, jitter_s=0.01), seed=7)[1]
    assert a == b


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"loss": 1.5}, "probability"),
        ({"latency_s": -1}, "latency_s"),
        ({"restore_at_s": 3.0}, "restore_at_s"),
    ],
)
def test_fault_spec_validation(kw, message) -> None:
    with pytest.raises(ValueError, match=message):
        FaultSpec(**kw)


def test_parse_link_fault_and_at() -> None:
    i, spec = parse_link_fault("2:loss=0.3,latency=80,dup=0.1", FaultSpec(), 4)
    assert (
        i == 2
        and spec.loss == 0.3
        and spec.latency_s == pytest.approx(0.08)
        and spec.duplicate == 0.1
    )
    assert parse_at("1@12.5", 4, "--drop-link") == (1, 12.5, None)
    assert parse_at("1@12:20", 4, "--drop-link") == (1, 12.0, 20.0)
    for bad in ("x:loss=1", "9:loss=0.1", "1:speed=3", "1:loss=abc"):
        with pytest.raises(ValueError):
            parse_link_fault(bad, FaultSpec(), 4)
    for bad in ("1", "7@3", "1@x", "1@5:4"):
        with pytest.raises(ValueError):
            parse_at(bad, 4, "--drop-link")


@pytest.mark.parametrize("n", [41, 64])
def test_px4_layout_holds_at_most_40_vehicles_per_host(n) -> None:
    """Companion port 14540+40 is vehicle 0's autopilot port 14580: the layout ends at 40."""
    assert len(parse_connections(["px4"], 40)) == 40  # the largest fleet that fits
    for make in (
        lambda: parse_connections(["px4"], n),
        lambda: autopilot_links("px4", n),
    ):
        with pytest.raises(ValueError) as exc:
            make()
        msg = str(exc.value)
        assert "\n" not in msg and "at most 40 vehicles per host" in msg
        assert "--profile ardupilot" in msg and "connection strings" in msg
    assert len(autopilot_links("ardupilot", n)) == n  # what the message offers instead
