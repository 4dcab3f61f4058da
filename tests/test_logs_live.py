"""The live view: a Foxglove WebSocket client on loopback receives the advertised channels."""

import base64
import json
import re
import struct
import time

import numpy as np
import pytest
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory
from websockets.sync.client import connect

from dpafsa.fields import ObstacleSet
from dpafsa.logs.channels import TOPICS
from dpafsa.logs.live import LivePublisher, replay
from dpafsa.metrics import formation_error
from dpafsa.types import Trajectory

pytestmark = pytest.mark.network

# foxglove-sdk 0.30 serves the Foxglove WebSocket protocol under this subprotocol name
# (it refuses the older "foxglove.websocket.v1"); ops and binary frames are the same
SUBPROTOCOL = "foxglove.sdk.v1"
OP_MESSAGE_DATA, OP_TIME = 0x01, 0x02
N = 4
SLOTS = np.array([[0.0, 0, 0], [5, 0, 0], [0, 5, 0], [5, 5, 0]])
OBSTACLES = ObstacleSet.from_lists(spheres=[((10.0, 0.0, 3.0), 2.0)])


def _frames(k_max, rng):
    t = 0.02 * np.arange(k_max)
    p = rng.normal(size=(k_max, N, 3)) * 10
    v = rng.normal(size=(k_max, N, 3))
    lp = rng.normal(size=(k_max, 3))
    slot_of = np.tile(np.arange(N), (k_max, 1))
    slot_of[2:] = [1, 0, 2, 3]  # one allocation event at k = 2
    return t, p, v, lp, slot_of


class Client:
    """A minimal Foxglove WebSocket client (serverInfo, advertise, subscribe, messageData)."""

    def __init__(self, ws):
        self.ws = ws
        assert ws.subprotocol == SUBPROTOCOL
        self.info = json.loads(self.ws.recv(timeout=10))
        assert self.info["op"] == "serverInfo"
        adv = json.loads(self.ws.recv(timeout=10))
        assert adv["op"] == "advertise"
        self.channels = {c["topic"]: c for c in adv["channels"]}
        self.sub_topic = {}

    def subscribe(self, pub, topics):
        """Subscribe and wait until the server has applied it (it does so asynchronously)."""
        subs = []
        for topic in topics:
            sid = len(self.sub_topic) + 1
            self.sub_topic[sid] = topic
            subs.append({"id": sid, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        chans = [c for c in pub.channels.channels() if c.topic() in topics]
        deadline = time.monotonic() + 10
        while not all(c.has_sinks() for c in chans):
            assert time.monotonic() < deadline, "subscription not applied"
            time.sleep(0.005)

    def collect(self, until, timeout=10.0):
        """Messages (topic, log_time_ns, payload) until ``until(messages)`` holds."""
        got, end = [], time.monotonic() + timeout
        while not until(got):
            msg = self.ws.recv(timeout=max(0.01, end - time.monotonic()))
            if isinstance(msg, bytes) and msg[0] == OP_MESSAGE_DATA:
                sid, log_ns = struct.unpack_from("<IQ", msg, 1)
                got.append((self.sub_topic[sid], log_ns, msg[13:]))
        return got

    def decoder(self, topic):
        c = self.channels[topic]
        if c["encoding"] == "json":
            return json.loads
        schema = Schema(id=1, name=c["schemaName"], encoding="protobuf",
                        data=base64.b64decode(c["schema"]))  # fmt: skip
        return DecoderFactory().decoder_for("protobuf", schema)


def _connect(pub):
    return connect(pub.url, subprotocols=[SUBPROTOCOL], open_timeout=10)


def _count(topic, n):
    return lambda got: sum(m[0] == topic for m in got) >= n


def test_client_receives_the_advertised_channels_and_messages():
    rng = np.random.default_rng(7)
    k_max = 5
    t, p, v, lp, slot_of = _frames(k_max, rng)
    with LivePublisher(
        slots=SLOTS, n_vehicles=N, obstacles=OBSTACLES, port=0, max_rate_hz=None
    ) as pub:
        assert pub.url == f"ws://127.0.0.1:{pub.port}" and pub.port > 0
        with _connect(pub) as ws:
            client = Client(ws)
            assert "time" in client.info["capabilities"]
            assert {tp: c["schemaName"] for tp, c in client.channels.items()} == TOPICS
            client.subscribe(pub, TOPICS)
            for k in range(k_max):
                pub.publish_frame(t[k], p[k], v[k], slot_of[k], lp[k])
            got = client.collect(_count("/swarm/series", k_max))
    tf_msgs = [m for m in got if m[0] == "/tf"]
    assert [m[1] for m in tf_msgs] == np.rint(t * 1e9).astype(int).tolist()
    dec = client.decoder("/tf")
    for k, (_, _, payload) in enumerate(tf_msgs):
        by = {tf.child_frame_id: tf.translation for tf in dec(payload).transforms}
        got_p = [[by[f"uav{i}"].x, by[f"uav{i}"].y, by[f"uav{i}"].z] for i in range(N)]
        np.testing.assert_array_equal(got_p, p[k])  # exact, as in run.mcap
    # the series carries the same errors as the metrics compute for these frames
    traj = Trajectory(t=t, p=p, v=v, u=np.zeros_like(p), leader_p=lp, leader_v=np.zeros_like(lp),
                      slot_of=slot_of, slots=SLOTS, alive=np.ones((k_max, N), bool))  # fmt: skip
    _, big_e = formation_error(traj)
    series = [json.loads(m[2]) for m in got if m[0] == "/swarm/series"]
    np.testing.assert_array_equal([s["E_m"] for s in series], big_e)
    events = [json.loads(m[2]) for m in got if m[0] == "/allocation"]
    assert events[-1]["slot_of"] == [1, 0, 2, 3] and events[-1]["changed"] == [0, 1]
    obstacles = [m for m in got if m[0] == "/scene/obstacles"]
    (ent,) = client.decoder("/scene/obstacles")(obstacles[0][2]).entities
    assert len(ent.spheres) == 1 and ent.spheres[0].size.x == 4.0


def test_a_late_subscriber_gets_the_latched_scene():
    rng = np.random.default_rng(8)
    t, p, v, lp, slot_of = _frames(3, rng)
    with LivePublisher(
        slots=SLOTS, n_vehicles=N, obstacles=OBSTACLES, port=0, max_rate_hz=None
    ) as pub:
        for k in range(3):  # published before anyone listens
            pub.publish_frame(t[k], p[k], v[k], slot_of[k], lp[k])
        with _connect(pub) as ws:
            client = Client(ws)
            client.subscribe(pub, ["/scene/obstacles"])
            pub.publish_frame(t[-1] + 0.02, p[-1], v[-1], slot_of[-1], lp[-1])
            got = client.collect(lambda g: len(g) > 0)
    assert got[0][0] == "/scene/obstacles" and got[0][1] == 0  # the original message, again


def test_rate_ceiling_and_replay_pacing():
    # fake clock: calls every 5 ms with a 50 Hz ceiling publish one call in four
    now = [0.0]
    pub = LivePublisher(slots=SLOTS, n_vehicles=N, port=0, clock=lambda: now[0])
    try:
        sent = []
        for _ in range(20):
            sent.append(pub.publish_frame(0.0, np.zeros((N, 3)), np.zeros((N, 3)),
                                          np.arange(N), np.zeros(3)))  # fmt: skip
            now[0] += 0.005
        assert sent == [k % 4 == 0 for k in range(20)]
        assert (pub.n_published, pub.n_skipped) == (5, 15)
    finally:
        pub.close()

    rng = np.random.default_rng(9)
    t, p, v, lp, slot_of = _frames(6, rng)
    traj = Trajectory(t=t, p=p, v=v, u=np.zeros_like(p), leader_p=lp, leader_v=np.zeros_like(lp),
                      slot_of=slot_of, slots=SLOTS, alive=np.ones((6, N), bool))  # fmt: skip
    clock = [0.0]
    waits = []

    def sleep(s):
        waits.append(s)
        clock[0] += s

    with LivePublisher(slots=SLOTS, port=0, max_rate_hz=None) as pub:
        assert replay(pub, traj, speed=2.0, clock=lambda: clock[0], sleep=sleep) == 6
    np.testing.assert_allclose(np.cumsum(waits), t[1:] / 2.0)


def test_bad_options_are_one_line_errors():
    with LivePublisher(slots=SLOTS, port=0) as pub:
        with pytest.raises(ValueError, match=r"^port: cannot serve on 127\.0\.0\.1"):
            LivePublisher(slots=SLOTS, port=pub.port)
    with pytest.raises(ValueError, match="^port: must be in 0..65535"):
        LivePublisher(slots=SLOTS, port=70000)
    with pytest.raises(ValueError, match="^max_rate_hz"):
        LivePublisher(slots=SLOTS, port=0, max_rate_hz=0)


def test_cli_run_live_replays_and_exits(tmp_path, cli_in_process):
    r = cli_in_process("run", "paper-open", "--method", "static", "--set", "sim.t_end_s=0.3",
                       "--out", tmp_path / "r", "--no-figures", "--live",
                       "--live-port", "0")  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "live view: ws://127.0.0.1:" in r.stdout
    # 16 samples; a frame that a loaded machine delivers late may be skipped by the ceiling
    n = int(re.search(r"live view: (\d+) frames published", r.stdout).group(1))
    assert 1 <= n <= 16


def test_bench_live_publish_row():
    from dpafsa.bench.logs import LOOP_BUDGET_MS, bench_live_publish

    r = bench_live_publish(n_vehicles=2, frames=150)
    assert r["name"] == "live_publish_frame_n2" and r["unit"] == "ms"
    assert r["yardstick_value"] == LOOP_BUDGET_MS and r["client_messages"] > 0
    assert r["ratio"] == pytest.approx(LOOP_BUDGET_MS / r["median"])
