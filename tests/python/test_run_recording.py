"""`visync run` recordings, read as a user would: with the Python mcap reader."""
import json
import signal
import subprocess
import time

from mcap.reader import make_reader


def read_mcap(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, "the file was closed with a summary section"
        messages = [(s, c, m) for s, c, m in reader.iter_messages()]
    return summary, messages


def test_run_recording_uses_foxglove_schemas(visync_bin, models, tmp_path):
    out = tmp_path / "ch4"
    subprocess.run([visync_bin, "run", models / "ch4_pose.toml", "--out", out, "--no-plots"], check=True, capture_output=True)
    summary, messages = read_mcap(out / "run.mcap")
    schemas = {s.name for s in summary.schemas.values()}
    assert {"foxglove.FrameTransforms", "foxglove.SceneUpdate"} <= schemas
    by_topic = {}
    for schema, channel, message in messages:
        assert channel.message_encoding == "json"
        by_topic.setdefault(channel.topic, []).append((schema.name, json.loads(message.data)))
    tf = by_topic["/tf"]
    assert all(name == "foxglove.FrameTransforms" for name, _ in tf)
    children = {t["child_frame_id"] for t in tf[0][1]["transforms"]}
    assert {f"body{i}" for i in range(1, 6)} <= children
    assert "body2/estimate/1" in children
    # The last recorded pose of body 1 equals summary.json's final pose.
    final = json.loads((out / "summary.json").read_text())
    last = {t["child_frame_id"]: t for t in tf[-1][1]["transforms"]}
    pos = last["body1"]["translation"]
    assert [pos["x"], pos["y"], pos["z"]] == final["bodies"][0]["position"]
    # Per-edge error channels plot: flat numbers, converging.
    edge = [m for _, m in by_topic["/edges/2_1"]]
    assert edge[0]["position_error_m"] > 1.0
    assert edge[-1]["position_error_m"] < 1e-6
    scene = by_topic["/scene"][0][1]
    ids = {e["id"] for e in scene["entities"]}
    assert "visibility" in ids and "body1" in ids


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
