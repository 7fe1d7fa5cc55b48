"""`visync run` and `visync spawn` of ch4_pose write the same recording:
the same channels with the same schemas, protobuf-encoded, and poses that
decode to each summary's final state."""
import json
import math
import subprocess

from test_run_recording import by_topic, read_mcap, rotvec


def channel_set(summary):
    return {(c.topic, summary.schemas[c.schema_id].name, c.message_encoding) for c in summary.channels.values()}


def final_poses(messages):
    tf = by_topic(messages)["/tf"]
    last = {t.child_frame_id: t for t in tf[-1][2].transforms}
    return last


def test_run_and_spawn_write_the_same_channels_and_final_state(visync_bin, models, tmp_path):
    run_out, spawn_out = tmp_path / "run", tmp_path / "spawn"
    subprocess.run([visync_bin, "run", models / "ch4_pose.toml", "--out", run_out, "--no-plots"],
                   check=True, capture_output=True, timeout=300)
    subprocess.run([visync_bin, "spawn", models / "ch4_pose.toml", "--out", spawn_out, "--record-every", "5"],
                   check=True, capture_output=True, timeout=300)
    recordings = {}
    for name, out in [("run", run_out), ("spawn", spawn_out)]:
        summary, messages = read_mcap(out / "run.mcap")
        final = json.loads((out / "summary.json").read_text())
        recordings[name] = (summary, messages, final)
    (rs, rm, rf), (ss, sm, sf) = recordings["run"], recordings["spawn"]
    assert channel_set(rs) == channel_set(ss)
    assert all(enc == "protobuf" for _, _, enc in channel_set(rs))
    assert len(channel_set(rs)) == 1 + 1 + 2 + 3 * 4  # /tf /metrics /scene /visibility, 4 edges
    # Same run, bit for bit; the recorded final poses are the summaries'.
    assert rf["final_state_sha256"] == sf["final_state_sha256"]
    for final, messages in [(rf, rm), (sf, sm)]:
        last = final_poses(messages)
        for i, body in enumerate(final["bodies"], start=1):
            t = last[f"body{i}"]
            assert [t.translation.x, t.translation.y, t.translation.z] == body["position"]
            for a, b in zip(rotvec(t.rotation), body["rotation_vector"]):
                assert math.isclose(a, b, rel_tol=0, abs_tol=1e-9)
    # Both record every 5th step (1001 samples of 5000 steps): the same
    # messages at the same times on the per-step channels.
    for topic in ["/tf", "/metrics", "/edges/2_1", "/edges/5_3"]:
        a = [(t, m.SerializeToString()) for _, t, m in by_topic(rm)[topic]]
        b = [(t, m.SerializeToString()) for _, t, m in by_topic(sm)[topic]]
        assert a == b, topic
