"""The Python peers of `visync bench --peers` (benches/peers/edge_step.py):
the two compute the same closed loop, and `--serve` (how the bench runs
them in turns with its own edge-step) runs the slices it is asked for and
refuses a bad request."""
import json
import subprocess
import sys

from conftest import ROOT

SCRIPT = ROOT / "benches" / "peers" / "edge_step.py"


def test_numba_and_numpy_peers_compute_the_same_loop():
    out = subprocess.run(
        [sys.executable, SCRIPT, "--bodies", "21", "--check"], capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["max_difference"] < 1e-9


def test_serve_runs_slices_and_refuses_a_bad_request():
    p = subprocess.Popen(
        [sys.executable, SCRIPT, "--bodies", "21", "--serve"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        ready = json.loads(p.stdout.readline())
        assert ready["ready"] is True and ready["bodies"] == 21

        def ask(line):
            p.stdin.write(line + "\n")
            p.stdin.flush()
            return json.loads(p.stdout.readline())

        a = ask("numba 0.05")
        assert a["seconds"] >= 0.05 and a["steps"] >= 100 and a["steps"] % 100 == 0
        # A zero slice still runs the peer's smallest batch: the bench's
        # `--steps` mode asks for those.
        assert ask("numpy 0")["steps"] == 10
        assert ask("numba 0")["steps"] == 100
        p.stdin.write("cuda 1\n")
        p.stdin.flush()
        assert p.wait(timeout=60) == 2
        assert "bad request 'cuda 1'" in p.stderr.read()
    finally:
        p.kill()
        p.wait()
