"""Recordings read as a user would: the Python `mcap` reader with the
`mcap-protobuf-support` decoder (every channel is protobuf-encoded)."""
import json
import math
import signal
import subprocess
import time

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def read_mcap(path):
    """The summary and every (schema, channel, message, decoded) of a finished recording."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None, "the file was closed with a summary section"
        messages = list(reader.iter_decoded_messages())
    return summary, messages


def by_topic(messages):
    out = {}
    for schema, channel, message, decoded in messages:
        assert channel.message_encoding == "protobuf", channel.topic
        assert schema.encoding == "protobuf", channel.topic
        out.setdefault(channel.topic, []).append((schema.name, message.log_time, decoded))
    return out


def rotvec(q):
    """Rotation vector of a unit quaternion (angle ≤ π)."""
    s = math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z)
    if s == 0.0:
        return [0.0, 0.0, 0.0]
    w = q.w
    if w < 0:  # the same rotation with the angle in [0, π]
        s, w, sign = s, -w, -1.0
    else:
        sign = 1.0
    angle = 2.0 * math.atan2(s, w)
    return [sign * angle * c / s for c in (q.x, q.y, q.z)]


def test_run_recording_uses_foxglove_schemas(visync_bin, models, tmp_path):
    out = tmp_path / "ch4"
    subprocess.run([visync_bin, "run", models / "ch4_pose.toml", "--out", out, "--no-plots"], check=True, capture_output=True)
    summary, messages = read_mcap(out / "run.mcap")
    schemas = {s.name for s in summary.schemas.values()}
    assert {"foxglove.FrameTransforms", "foxglove.SceneUpdate", "foxglove.ImageAnnotations"} <= schemas
    topics = by_topic(messages)
    tf = topics["/tf"]
    assert all(name == "foxglove.FrameTransforms" for name, _, _ in tf)
    children = {t.child_frame_id for t in tf[0][2].transforms}
    assert {f"body{i}" for i in range(1, 6)} <= children
    assert "body2/estimate/1" in children
    # The last recorded pose of body 1 equals summary.json's final pose.
    final = json.loads((out / "summary.json").read_text())
    last = {t.child_frame_id: t for t in tf[-1][2].transforms}
    pos = last["body1"].translation
    assert [pos.x, pos.y, pos.z] == final["bodies"][0]["position"]
    # Per-edge error channels plot: flat numbers, converging.
    edge = [m for _, _, m in topics["/edges/2_1"]]
    assert edge[0].position_error_m > 1.0
    assert edge[-1].position_error_m < 1e-6
    scene = topics["/scene"][0][2]
    ids = {e.id for e in scene.entities}
    assert "body1" in ids and "estimate/2_1" in ids
    assert topics["/visibility"][0][2].entities[0].id == "visibility"
    # The camera view of edge 2→1: the image f and the predicted f̄, four
    # points each; the observer starts from the truth, so they coincide
    # at t = 0 (within the pixel noise).
    view = topics["/camera/2_1"][0][2]
    f, fbar = view.points
    assert len(f.points) == 4 and len(fbar.points) == 4
    for a, b in zip(f.points, fbar.points):
        assert abs(a.x - b.x) < 1.0 and abs(a.y - b.y) < 1.0


def test_ctrl_c_closes_the_recording_and_marks_the_summary(visync_bin, models, tmp_path):
    # A long run (10^6 steps) interrupted with SIGINT.
    text = (models / "ch3_attitude_gain_a.toml").read_text().replace("duration = 30.0", "duration = 3000.0")
    scenario = tmp_path / "long.toml"
    scenario.write_text(text)
    out = tmp_path / "long"
    proc = subprocess.Popen([visync_bin, "run", scenario, "--out", out, "--no-plots"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    time.sleep(0.7)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    final = json.loads((out / "summary.json").read_text())
    assert final["aborted"].startswith("interrupted at step")
    assert 0 < final["steps"] < 3_000_000
    summary, messages = read_mcap(out / "run.mcap")
    assert len(messages) > 0
