"""`--live` on `visync run` and `visync spawn`: a WebSocket client speaking
the Foxglove protocol subscribes to the advertised channels and receives and
decodes the scene while the run goes (the same channels as run.mcap)."""
import base64
import json
import queue
import re
import signal
import subprocess
import threading
import time

import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.sync.client import connect

# The SDK's server speaks the Foxglove WebSocket protocol under this name
# (v1: schemas inline in the advertisement).
SUBPROTOCOL = "foxglove.sdk.v1"


def message_class(schema_b64, name):
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def long_scenario(models, tmp_path, name):
    """The scenario made long enough (10⁹ steps, hours) that no machine
    finishes it before the client is done: it is interrupted once the scene
    arrived (3 000 s finished first on an idle machine)."""
    text = (models / name).read_text()
    text = re.sub(r"(?m)^duration = .*$", "duration = 1000000.0", text)
    assert "duration = 1000000.0" in text
    path = tmp_path / "long.toml"
    path.write_text(text)
    return path


def drain(stream, lines):
    # A reader thread: the process never blocks on a full stderr pipe.
    for line in iter(stream.readline, b""):
        lines.put(line)


def receive_scene(port, n_channels):
    """Wait for the `n_channels` channels, subscribe to every one; return
    the advertisement and the first `/scene` message, decoded with the
    schema the server advertised."""
    with connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], open_timeout=20) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        channels = {}
        # Bounded. A client that connects while the recorder still creates
        # its channels gets them in several advertisements, so wait for all
        # of them, not for `/scene` alone (which missed `/visibility` once).
        for _ in range(1000):
            if len(channels) >= n_channels:
                break
            msg = ws.recv(timeout=20)
            if isinstance(msg, str):
                msg = json.loads(msg)
                if msg["op"] == "advertise":
                    channels.update({c["id"]: c for c in msg["channels"]})
        subs = list(channels.values())
        ws.send(json.dumps({"op": "subscribe",
                            "subscriptions": [{"id": n, "channelId": c["id"]} for n, c in enumerate(subs)]}))
        scene_sub = next(n for n, c in enumerate(subs) if c["topic"] == "/scene")
        scene = subs[scene_sub]
        assert scene["encoding"] == "protobuf" and scene["schemaName"] == "foxglove.SceneUpdate"
        scene_type = message_class(scene["schema"], "foxglove.SceneUpdate")
        for _ in range(1_000_000):  # bounded: the scene comes every 100 records
            data = ws.recv(timeout=30)
            # Message data: opcode 1, u32 subscription id, u64 log time, payload.
            if isinstance(data, bytes) and data[0] == 1 and int.from_bytes(data[1:5], "little") == scene_sub:
                return subs, int.from_bytes(data[5:13], "little"), scene_type.FromString(data[13:])
        raise AssertionError("no scene message")


@pytest.mark.parametrize("front", ["run", "spawn"])
def test_live_serves_the_scene_to_a_websocket_client(visync_bin, models, tmp_path, front):
    scenario = long_scenario(models, tmp_path, "ch4_pose.toml")
    out = tmp_path / "out"
    if front == "run":
        cmd = [visync_bin, "run", scenario, "--out", out, "--no-plots", "--samples", "1000000"]
    else:
        cmd = [visync_bin, "spawn", scenario, "--out", out, "--processes", "1", "--shared-session"]
    proc = subprocess.Popen(cmd + ["--live", "--live-port", "0"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    lines = queue.Queue()
    threading.Thread(target=drain, args=(proc.stderr, lines), daemon=True).start()
    err = b""
    try:
        # The server prints its port (0 asks for a free one) when it listens.
        deadline = time.monotonic() + 120
        port = None
        while port is None and time.monotonic() < deadline and proc.poll() is None:
            try:
                err += lines.get(timeout=1)
            except queue.Empty:
                continue
            m = re.search(rb"live on ws://127\.0\.0\.1:(\d+)", err)
            port = m and int(m.group(1))
        assert port, err
        # The channels of run.mcap: 4, and 3 per edge (ch4_pose: 4 edges).
        subs, log_time, update = receive_scene(port, 4 + 3 * 4)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=30)
    # The channels of run.mcap (ch4_pose: 4 edges), and the scene's bodies
    # and estimate frames.
    topics = {c["topic"] for c in subs}
    assert {"/tf", "/metrics", "/scene", "/visibility"} <= topics
    assert {"/edges/2_1", "/camera/2_1", "/camera/2_1/image", "/edges/5_3"} <= topics
    assert len(topics) == 4 + 3 * 4
    assert all(c["encoding"] == "protobuf" for c in subs)
    ids = {e.id for e in update.entities}
    assert {f"body{i}" for i in range(1, 6)} <= ids
    assert "estimate/2_1" in ids
    # Stamped with simulated time (the log time of every message).
    assert 0 <= log_time < 10**6 * 10**9
    # Interrupted, the run still finished its outputs.
    assert (out / "summary.json").exists() and (out / "run.mcap").exists()
    assert proc.returncode == (130 if front == "run" else 1), err
