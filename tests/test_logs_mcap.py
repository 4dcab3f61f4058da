"""run.mcap read back with the reference MCAP reader, against trajectory.npz."""

import json
import sys

import numpy as np
import pytest
from mcap.decoder import DecoderFactory as _Factory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

import dpafsa
from dpafsa.logs import record
from dpafsa.logs.channels import SATURATION_RATIO, TOPICS
from dpafsa.metrics import formation_error

# a vehicle is lost mid-run: the assignment changes (allocation events) and so does `alive`
LOSS = "faults.vehicle_failures=[{vehicle: 3, t_s: 1.5}]"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    res = dpafsa.run("paper-obstacles", LOSS, method="hungarian-dp", sim={"t_end_s": 3.0})
    folder = res.save(tmp_path_factory.mktemp("run") / "po", figures=False)
    path = record.write_result_mcap(res, folder)
    return res, folder, path


class JsonDecoder(_Factory):
    def decoder_for(self, message_encoding, schema):
        return json.loads if message_encoding == "json" else None


def _messages(path, topic=None):
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory(), JsonDecoder()])
        topics = None if topic is None else [topic]
        return [
            (channel.topic, message.log_time, message.publish_time, decoded)
            for _, channel, message, decoded in reader.iter_decoded_messages(topics=topics)
        ]


def test_channels_schemas_and_counts(run):
    res, _, path = run
    tr = res.trajectory
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert reader.get_header().profile == "dpafsa"
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    chans = {c.topic: c for c in summary.channels.values()}
    assert set(chans) == set(TOPICS)
    for topic, chan in chans.items():
        schema = summary.schemas[chan.schema_id]
        assert schema.name == TOPICS[topic]
        foxglove = TOPICS[topic].startswith("foxglove.")
        assert chan.message_encoding == ("protobuf" if foxglove else "json")
        assert schema.encoding == ("protobuf" if foxglove else "jsonschema")
    counts = {t: summary.statistics.channel_message_counts[c.id] for t, c in chans.items()}

    # brute-force oracles from the npz arrays
    t_n = tr.t.shape[0]
    slot_change = np.any(tr.slot_of[1:] != tr.slot_of[:-1], axis=1)
    alive_change = np.any(tr.alive[1:] != tr.alive[:-1], axis=1)
    a_max = res.problem.dynamics.a_max_mps2
    sat = np.linalg.norm(tr.u, axis=2) >= a_max * SATURATION_RATIO
    sat_change = np.any(sat[1:] != sat[:-1], axis=1)
    assert slot_change.sum() >= 1 and alive_change.sum() == 1  # the fixture exercises events
    assert counts == {
        "/tf": t_n,
        "/swarm/series": t_n,
        "/scene/obstacles": 1,
        "/scene/swarm": 1 + int((slot_change | alive_change).sum()),
        "/allocation": 1 + int(slot_change.sum()),
        "/control/activity": 1 + int(sat_change.sum()),
    }
    assert summary.statistics.message_start_time == 0
    assert summary.statistics.message_end_time == round(tr.t[-1] * 1e9)
    run_meta = json.loads(meta["dpafsa.summary"]["escape"])
    assert run_meta == res.sim.escape
    assert meta["dpafsa.run"]["scenario"] == "paper-obstacles"


def test_positions_and_times_equal_the_npz(run):
    res, folder, path = run
    with np.load(folder / "trajectory.npz") as z:
        t, p, lp = z["t"], z["p"], z["leader_p"]
    msgs = _messages(path, "/tf")
    want_ns = np.rint(t * 1e9).astype(np.int64)
    np.testing.assert_array_equal([m[1] for m in msgs], want_ns)
    n = p.shape[1]
    got = np.empty_like(p)
    got_lp = np.empty_like(lp)
    for k, (_, log_ns, _, tfs) in enumerate(msgs):
        by = {tf.child_frame_id: tf for tf in tfs.transforms}
        assert set(by) == {"leader", *(f"uav{i}" for i in range(n))}
        for tf in by.values():
            assert tf.parent_frame_id == "world"
            assert tf.timestamp.seconds * 10**9 + tf.timestamp.nanos == log_ns
            q = tf.rotation
            assert (q.x, q.y, q.z, q.w) == (0.0, 0.0, 0.0, 1.0)
        for i in range(n):
            tr_ = by[f"uav{i}"].translation
            got[k, i] = tr_.x, tr_.y, tr_.z
        got_lp[k] = (
            by["leader"].translation.x,
            by["leader"].translation.y,
            by["leader"].translation.z,
        )
    np.testing.assert_array_equal(got, p)  # exact: float64 on the wire
    np.testing.assert_array_equal(got_lp, lp)


def test_series_and_allocation_events_equal_the_npz(run):
    res, _, path = run
    tr = res.trajectory
    e, big_e = formation_error(tr)
    series = _messages(path, "/swarm/series")
    np.testing.assert_array_equal([m[3]["t_s"] for m in series], tr.t)
    got_e = np.array([[np.nan if x is None else x for x in m[3]["e_m"]] for m in series])
    np.testing.assert_array_equal(got_e, e)
    np.testing.assert_array_equal([m[3]["E_m"] for m in series], big_e)
    np.testing.assert_array_equal([m[3]["speed_mps"] for m in series], np.linalg.norm(tr.v, axis=2))
    np.testing.assert_array_equal([m[3]["n_alive"] for m in series], tr.alive.sum(axis=1))
    assert any(None in m[3]["e_m"] for m in series)  # the lost vehicle has no error

    events = _messages(path, "/allocation")
    ks = [0, *(1 + np.flatnonzero(np.any(tr.slot_of[1:] != tr.slot_of[:-1], axis=1)))]
    assert [m[1] for m in events] == [round(tr.t[k] * 1e9) for k in ks]
    for (_, _, _, ev), k in zip(events, ks, strict=True):
        assert ev["slot_of"] == tr.slot_of[k].tolist()
        assert ev["alive"] == tr.alive[k].tolist()
        prev = tr.slot_of[k - 1] if k else np.full(tr.n_vehicles, -2)
        assert ev["changed"] == np.flatnonzero(tr.slot_of[k] != prev).tolist()
        assert ev["n_changed"] == len(ev["changed"])


def test_obstacles_and_swarm_scene(run):
    res, _, path = run
    obs = res.problem.obstacles
    ((_, t0, _, upd),) = _messages(path, "/scene/obstacles")
    assert t0 == 0
    (ent,) = upd.entities
    assert ent.frame_id == "world"
    assert len(ent.spheres) == len(obs.spheres_r) and len(ent.cubes) == len(obs.box_lo)
    assert len(ent.cylinders) == len(obs.cyl_r)
    for sp, c, r in zip(ent.spheres, obs.spheres_c, obs.spheres_r, strict=True):
        pos = sp.pose.position
        assert (pos.x, pos.y, pos.z) == tuple(c) and sp.size.x == 2 * r
    for cy, c, r, z0, z1 in zip(
        ent.cylinders, obs.cyl_c, obs.cyl_r, obs.cyl_z0, obs.cyl_z1, strict=True
    ):
        pos = cy.pose.position
        assert (pos.x, pos.y) == tuple(c) and pos.z == 0.5 * (z0 + z1)
        assert (cy.size.x, cy.size.z) == (2 * r, z1 - z0)
    for cu, lo, hi in zip(ent.cubes, obs.box_lo, obs.box_hi, strict=True):
        assert (cu.size.x, cu.size.y, cu.size.z) == tuple(hi - lo)

    tr = res.trajectory
    scenes = _messages(path, "/scene/swarm")
    last = scenes[-1][3]
    by = {e.id: e for e in last.entities}
    assert set(by) == {"leader", "slots", *(f"uav/{i}" for i in range(tr.n_vehicles))}
    assert all(by[f"uav/{i}"].frame_id == f"uav{i}" and by[f"uav/{i}"].frame_locked
               for i in range(tr.n_vehicles))  # fmt: skip
    # the slots drawn are the occupied ones, at their offsets in the leader frame
    occupied = sorted(set(tr.slot_of[-1][tr.alive[-1]].tolist()))
    got = [(c.pose.position.x, c.pose.position.y, c.pose.position.z) for c in by["slots"].cubes]
    assert got == [tuple(tr.slots[s]) for s in occupied]
    assert by["uav/3"].spheres[0].color.a < 1.0  # the lost vehicle is drawn grey


def test_export_of_the_folder_equals_run_mcap(run, tmp_path):
    res, folder, path = run
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(folder, copy)
    (copy / "run.mcap").unlink()
    out = record.export_run_folder(copy)
    assert out == copy / "run.mcap"

    def raw(p):
        with open(p, "rb") as fh:
            return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(fh).iter_messages()]

    assert raw(out) == raw(path)
    assert out.read_bytes() == path.read_bytes()  # the whole file: same run, same bytes


def test_an_interrupted_write_leaves_no_run_mcap(run, tmp_path, monkeypatch):
    res, _, _ = run
    target = tmp_path / "run.mcap"
    target.write_bytes(b"old")
    calls = []

    def boom(self, *a, **k):
        calls.append(1)
        if len(calls) > 10:
            raise KeyboardInterrupt

    monkeypatch.setattr(record.SwarmChannels, "log_sample", boom)
    with pytest.raises(KeyboardInterrupt):
        record.write_run_mcap(target, res.trajectory)
    assert target.read_bytes() == b"old"  # untouched, and no temporary file left behind
    assert [p.name for p in tmp_path.iterdir()] == ["run.mcap"]


def _cli_in_process(monkeypatch, capsys, *args):
    from dpafsa.cli import main

    monkeypatch.setattr(sys, "argv", ["dpafsa", *args])
    with pytest.raises(SystemExit) as exc:
        main()
    return exc.value.code, capsys.readouterr()


def test_cli_run_mcap_and_export_errors(tmp_path, monkeypatch, capsys):
    out = tmp_path / "r"
    code, cap = _cli_in_process(monkeypatch, capsys, "run", "paper-open", "--method",
                                "hungarian-dp", "--set", "sim.t_end_s=0.5", "--out", str(out),
                                "--no-figures", "--mcap")  # fmt: skip
    assert code == 0, cap.err
    with open(out / "run.mcap", "rb") as fh:
        stats = make_reader(fh).get_summary().statistics
    with np.load(out / "trajectory.npz") as z:
        n_t = z["t"].shape[0]
    assert stats.channel_message_counts and max(stats.channel_message_counts.values()) == n_t

    summary = tmp_path / "s"
    dpafsa.run("paper-open", method="static", sim={"t_end_s": 0.2}).save(summary, trajectory=False)
    for args, words in [
        ((str(out),), "choose a format"),
        ((str(tmp_path / "missing"), "--mcap"), "is not a folder"),
        ((str(tmp_path), "--mcap"), "not a dpafsa run folder"),
        ((str(summary), "--mcap"), "summary-only"),
    ]:
        code, cap = _cli_in_process(monkeypatch, capsys, "export", *args)
        assert code == 2, (args, cap)
        lines = cap.err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error:") and words in lines[0], cap.err
    assert not (summary / "run.mcap").exists()


def test_a_recording_frame_by_frame_equals_the_file_of_the_run(run, tmp_path):
    # what a HIL companion would record (LivePublisher without a server) is run.mcap
    from dpafsa.logs.live import LivePublisher, replay

    res, _, path = run
    tr = res.trajectory
    rec = tmp_path / "flight.mcap"
    with LivePublisher(
        slots=tr.slots, n_vehicles=tr.n_vehicles, obstacles=res.problem.obstacles,
        a_max_mps2=res.problem.dynamics.a_max_mps2, port=None, mcap_path=rec, max_rate_hz=None,
    ) as pub:  # fmt: skip
        assert pub.port is None and not rec.exists()  # appears complete or not at all
        replay(pub, tr, speed=1e9)

    def raw(p):
        with open(p, "rb") as fh:
            return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(fh).iter_messages()]

    assert raw(rec) == raw(path)

    with pytest.raises(RuntimeError):
        with LivePublisher(slots=tr.slots, port=None, mcap_path=rec, max_rate_hz=None) as pub:
            pub.publish_frame(0.0, tr.p[0], tr.v[0], tr.slot_of[0], tr.leader_p[0])
            raise RuntimeError("link lost")
    kept = tmp_path / "flight.partial.mcap"
    assert raw(kept)[0][0] == "/tf" and len(raw(rec)) == len(raw(path))  # old file untouched


def test_export_rebuilds_a_trials_jittered_obstacles(tmp_path):
    res = dpafsa.run("paper-obstacles", method="static", seed=3, trial=2, sim={"t_end_s": 0.2})
    folder = res.save(tmp_path / "trial", figures=False)
    scene = _messages(record.export_run_folder(folder), "/scene/obstacles")[0][3]
    got = [(s.pose.position.x, s.pose.position.y) for s in scene.entities[0].spheres]
    want = [tuple(c[:2]) for c in res.problem.obstacles.spheres_c]
    nominal = dpafsa.run("paper-obstacles", method="static", sim={"t_end_s": 0.2})
    assert got == want and want != [tuple(c[:2]) for c in nominal.problem.obstacles.spheres_c]


def test_activity_arrays_give_events_at_their_changes(run, tmp_path):
    res, _, _ = run
    tr = res.trajectory
    esc = np.zeros((tr.n_samples, tr.n_vehicles), bool)
    esc[5:9, 2] = True
    path = record.write_run_mcap(tmp_path / "a.mcap", tr, escape_active=esc)
    acts = _messages(path, "/control/activity")
    assert [m[1] for m in acts] == [round(tr.t[k] * 1e9) for k in (0, 5, 9)]
    assert [m[3]["escape_active"][2] for m in acts] == [False, True, False]
    assert all(m[3]["saturated"] is None and m[3]["safety_modified"] is None for m in acts)
    with pytest.raises(ValueError, match=r"^safety_modified: expected shape"):
        record.write_run_mcap(tmp_path / "b.mcap", tr, safety_modified=esc[:3])
    assert not (tmp_path / "b.mcap").exists()
