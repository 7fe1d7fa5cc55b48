"""`visync spawn --monitor-config FILE`: the file is a Zenoh configuration
the Python `eclipse-zenoh` client loads as is; the monitor watches a secure
run read-only and sees camera keys exactly on the visibility edges."""
import json
import socket
import subprocess
import time

import pytest

import zenoh  # tests/requirements.txt installs it: the test must run, not skip


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_monitor_config_watches_the_edges(visync_bin, models, tmp_path):
    text = (models / "ch4_pose.toml").read_text().replace("duration = 5.0", "duration = 1.5")
    scenario = tmp_path / "short.toml"
    scenario.write_text(text)
    monitor = tmp_path / "monitor.json5"
    port = free_port()
    out = tmp_path / "out"
    child = subprocess.Popen(
        [str(visync_bin), "spawn", str(scenario), "--processes", "5", "--realtime",
         "--run-id", "py", "--listen", f"tls/127.0.0.1:{port}", "--out", str(out),
         "--monitor-config", str(monitor)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )
    try:
        t = time.monotonic()
        while not monitor.exists():
            assert time.monotonic() - t < 30, "no monitor config written"
            time.sleep(0.02)
        keys = set()
        session = zenoh.open(zenoh.Config.from_file(str(monitor)))
        sub = session.declare_subscriber("visync/py/**", lambda s: keys.add(str(s.key_expr)))
        stop = b"\x03\x02py\x00\x01\x06forged"  # a well-formed Ctl::Stop
        t = time.monotonic()
        while child.poll() is None and time.monotonic() - t < 60:
            session.put("visync/py/ctl/stop", stop)  # read-only: reaches nobody
            time.sleep(0.05)
        sub.undeclare()
        session.close()
        _, err = child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == 0, err.decode()
    cameras = {k.removeprefix("visync/py/camera/") for k in keys if "/camera/" in k}
    # ch4: 2 sees 1, 3 sees 2, 4 sees 2, 5 sees 3.
    assert cameras == {"2/1", "3/2", "4/2", "5/3"}
    telemetry = {k.removeprefix("visync/py/telemetry/") for k in keys if "/telemetry/" in k}
    assert telemetry == {"1", "2", "3", "4", "5"}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["aborted"] is None
