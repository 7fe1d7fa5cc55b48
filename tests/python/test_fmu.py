"""FMI 2.0 Co-Simulation FMUs of visync, validated and driven by fmpy.

Needs `$VISYNC_TARGET_DIR/release/visync` and `libvisync_fmu.so` (built by
`cargo build --release --workspace`). The FMUs are written by `visync fmu`.
"""

import ctypes
import hashlib
import json
import math
import shutil
import struct
import subprocess
import tomllib
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
)
from fmpy.validation import validate_fmu

from conftest import ROOT, target_dir

TARGET = target_dir()
VISYNC = TARGET / "release" / "visync"
LIBRARY = TARGET / "release" / "libvisync_fmu.so"
SCENARIO = ROOT / "models" / "ch4_pose.toml"

# A missing binary fails every test of this file (conftest's fixture).
pytestmark = pytest.mark.usefixtures("fmu_binaries")

DISCARD, ERROR = 2, 3


# ------------------------------------------------------------------ fixtures


@pytest.fixture(scope="module")
def dist(tmp_path_factory):
    d = tmp_path_factory.mktemp("dist")
    subprocess.run([VISYNC, "fmu", "agent", "--out", d / "VisyncAgent.fmu"], check=True)
    subprocess.run(
        [VISYNC, "fmu", "network", SCENARIO, "--out", d / "ch4_pose.fmu"], check=True
    )
    subprocess.run([VISYNC, "run", SCENARIO, "--out", d / "run"], check=True)
    return d


@pytest.fixture(scope="module")
def summary(dist):
    return json.loads((dist / "run" / "summary.json").read_text())


class Slave:
    """An unzipped FMU instantiated with fmpy and a logger that records."""

    def __init__(self, fmu, tmp, name="inst", guid=None):
        self.dir = tmp / f"unzipped_{name}"
        if not self.dir.exists():
            with zipfile.ZipFile(fmu) as z:
                z.extractall(self.dir)
        self.md = read_model_description(fmu)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.messages = []
        Slave.last_messages = self.messages

        def logger(env, inst, status, category, message):
            self.messages.append((status, category.decode(), message.decode()))

        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(
            ctypes.CDLL(None).calloc
        )
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(ctypes.CDLL(None).free)
        self.fmu = FMU2Slave(
            guid=guid or self.md.guid,
            unzipDirectory=str(self.dir),
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName=name,
        )
        self.fmu.instantiate(callbacks=self.callbacks, loggingOn=True)

    def init(self, reals=None, ints=None, bools=None):
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.set(reals, ints, bools)
        self.fmu.exitInitializationMode()

    def set(self, reals=None, ints=None, bools=None):
        for values, f in ((reals, self.fmu.setReal), (ints, self.fmu.setInteger), (bools, self.fmu.setBoolean)):
            if values:
                f([self.vr[k] for k in values], list(values.values()))

    def get(self, names):
        return self.fmu.getReal([self.vr[n] for n in names])

    def errors(self):
        return [m for s, c, m in self.messages if s >= DISCARD]

    def close(self):
        self.fmu.freeInstance()


def expect_status(status, fn, *args):
    with pytest.raises(FMICallException) as e:
        fn(*args)
    assert e.value.status == status, str(e.value)


# ------------------------------------------------------------- the thesis math
# A plant and a camera written here, independently of the Rust core.


def hat(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def exp_so3(w):
    th = np.linalg.norm(w)
    W = hat(w)
    if th < 1e-8:
        return np.eye(3) + W + 0.5 * W @ W
    return np.eye(3) + math.sin(th) / th * W + (1 - math.cos(th)) / th**2 * W @ W


def log_so3(R):
    c = max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0))
    s = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    th = math.atan2(np.linalg.norm(s), c)
    if th < 1e-8:
        return s
    return th / math.sin(th) * s


def exp_se3(xi):
    v, w = np.asarray(xi[:3]), np.asarray(xi[3:])
    th = np.linalg.norm(w)
    W = hat(w)
    if th < 1e-8:
        V = np.eye(3) + 0.5 * W + W @ W / 6.0
    else:
        V = np.eye(3) + (1 - math.cos(th)) / th**2 * W + (th - math.sin(th)) / th**3 * W @ W
    return exp_so3(w), V @ v


def compose(a, b):
    return a[0] @ b[0], a[0] @ b[1] + a[1]


def inv_compose(a, b):
    return a[0].T @ b[0], a[0].T @ (b[1] - a[1])


def panoramic(q, lam, a, b):
    """(2.8) for a point q in the mirror frame."""
    d = math.hypot(a, b)
    x, y, z = q
    c = b * b * (d * z + a * np.linalg.norm(q)) / (a * a * (x * x + y * y) - b * b * z * z)
    s = lam * c / (2.0 * d + c * z)
    return [s * x, s * y]


def load_ch4():
    spec = tomllib.loads(SCENARIO.read_text())
    assert "leader" not in spec, "the test's leader moves with V_d only"
    cam = spec["defaults"]["camera"]
    assert cam["model"] == "panoramic"
    return spec, cam


# ------------------------------------------------------------------ the tests


def test_validate_both_kinds(dist):
    for fmu in ("VisyncAgent.fmu", "ch4_pose.fmu"):
        assert validate_fmu(str(dist / fmu)) == [], fmu
        names = zipfile.ZipFile(dist / fmu).namelist()
        assert "modelDescription.xml" in names
        assert any(n.startswith("binaries/linux64/") and n.endswith(".so") for n in names)
    assert "resources/scenario.toml" in zipfile.ZipFile(dist / "ch4_pose.fmu").namelist()


def test_simulate_network_reproduces_visync_run(dist, summary):
    h = summary["h"]
    names = []
    for b in summary["bodies"]:
        names += [f"body{b['id']}.p[{k}]" for k in (1, 2, 3)]
        names += [f"body{b['id']}.r[{k}]" for k in (1, 2, 3)]
    res = simulate_fmu(
        str(dist / "ch4_pose.fmu"),
        stop_time=summary["duration_s"],
        step_size=h,
        output_interval=h,
        output=names + ["step"],
    )
    last = res[-1]
    assert last["step"] == summary["steps"]
    for b in summary["bodies"]:
        i = b["id"]
        for k in range(3):
            assert abs(last[f"body{i}.p[{k + 1}]"] - b["position"][k]) <= 1e-9
            assert abs(last[f"body{i}.r[{k + 1}]"] - b["rotation_vector"][k]) <= 1e-9


def test_python_master_with_four_agents_reproduces_visync_run(dist, summary, tmp_path):
    spec, cam = load_ch4()
    h = spec["h"]
    steps = round(spec["duration"] / h)
    lam, a, b = cam["lambda"], cam["a"], cam["b"]
    d = math.hypot(a, b)
    g_is = (np.eye(3), np.array([0.0, 0.0, 2.0 * d]))
    points = [np.array(p) for p in spec["defaults"]["features"]]
    v_d = spec["law"]["v_d"]
    poses = [
        (exp_so3(np.array(bd.get("rotation", [0.0, 0.0, 0.0]))), np.array(bd["position"], float))
        for bd in spec["bodies"]
    ]
    assert all(e["unmeasured_steps"] == 0 for e in summary["edges"])

    def relative(i, j):  # g_sj = g_is⁻¹ g_wi⁻¹ g_wj
        return inv_compose(g_is, inv_compose(poses[i], poses[j]))

    def image(i, j):
        R, p = relative(i, j)
        return [c for pt in points for c in panoramic(R @ pt + p, lam, a, b)]

    agents = []
    for e in spec["edges"]:
        i, j = e["observer"] - 1, e["target"] - 1
        gains = spec["bodies"][i].get("gains", spec["defaults"]["gains"])
        R0, p0 = relative(i, j)
        r0 = log_so3(R0)
        s = Slave(dist / "VisyncAgent.fmu", tmp_path, name=f"agent{i + 1}")
        reals = {"camera.lambda": lam, "camera.a": a, "camera.b": b,
                 "k_c": gains["k_c"], "k_e": gains["k_e"]}
        for k in range(3):
            reals[f"d[{k + 1}]"] = e["d"][k]
            reals[f"estimate0.p[{k + 1}]"] = p0[k]
            reals[f"estimate0.r[{k + 1}]"] = r0[k]
        for k in range(6):
            reals[f"V_d[{k + 1}]"] = v_d[k]
        for n, pt in enumerate(points):
            for c, axis in enumerate("xyz"):
                reals[f"point[{n + 1}].{axis}"] = pt[c]
        s.init(reals, ints={"law": 2, "camera.model": 2, "n_points": len(points)},
               bools={"feedforward": spec["law"].get("feedforward", True)})
        f_vr = [s.vr[f"f[{k + 1}]"] for k in range(2 * len(points))]
        v_vr = [s.vr[f"V[{k + 1}]"] for k in range(6)]
        s.fmu.setBoolean([s.vr["measurement_valid"]], [True])
        agents.append((i, j, s, f_vr, v_vr))

    for k in range(steps):
        t = k * h
        # Jacobi over the agents: every image from the poses at t_k (design.md §5).
        frames = [image(i, j) for i, j, *_ in agents]
        commands = {0: v_d}
        for (i, j, s, f_vr, v_vr), f in zip(agents, frames):
            s.fmu.setReal(f_vr, f)
            s.fmu.doStep(t, h)
            commands[i] = s.fmu.getReal(v_vr)
        poses = [compose(g, exp_se3(np.array(commands[n]) * h)) for n, g in enumerate(poses)]

    for n, bd in enumerate(summary["bodies"]):
        R, p = poses[n]
        assert np.max(np.abs(p - np.array(bd["position"]))) <= 1e-9, (n, p, bd)
        assert np.max(np.abs(log_so3(R) - np.array(bd["rotation_vector"]))) <= 1e-9, (n, bd)
    for _, _, s, *_ in agents:
        assert s.errors() == []
        s.close()


def outputs(s):
    """Every Real output of an instance."""
    return s.fmu.getReal(
        [v.valueReference for v in s.md.modelVariables
         if v.causality == "output" and v.type == "Real"]
    )


def run_network(s, n, dt=0.01, h=0.001):
    """n communication steps of dt (= several simulation steps each)."""
    rows = []
    for _ in range(n):
        s.fmu.doStep(s.k * h, dt)
        s.k += round(dt / h)
        rows.append(outputs(s))
    return rows


def test_get_set_serialize_state_network(dist, tmp_path):
    s = Slave(dist / "ch4_pose.fmu", tmp_path, "net")
    s.init()
    s.k = 0
    run_network(s, 40)
    state = s.fmu.getFMUstate()
    k0 = s.k
    blob = s.fmu.serializeFMUstate(state)
    original = run_network(s, 30)
    s.fmu.setFMUstate(state)
    s.k = k0
    assert run_network(s, 30) == original
    # A fresh instance continues from the serialised state exactly.
    s2 = Slave(dist / "ch4_pose.fmu", tmp_path, "net2")
    st2 = s2.fmu.deSerializeFMUstate(blob)
    s2.fmu.setFMUstate(st2)
    s2.k = k0
    assert run_network(s2, 30) == original
    # With the leader override changing the continuation, and back.
    s.fmu.setFMUstate(state)
    s.k = k0
    s.set(reals={"leader.V[1]": 1.0}, bools={"leader.override": True})
    assert run_network(s, 30) != original
    for x in (s, s2):
        x.fmu.freeFMUstate(state if x is s else st2)
        assert x.errors() == []
        x.close()


def agent_params():
    spec, cam = load_ch4()
    reals = {"camera.lambda": cam["lambda"], "camera.a": cam["a"], "camera.b": cam["b"],
             "d[2]": 5.0, "V_d[1]": 0.707, "V_d[3]": 0.707,
             "estimate0.p[2]": 10.0, "estimate0.p[3]": 10.0, "estimate0.r[2]": 0.7}
    return reals


def test_get_set_serialize_state_agent(dist, tmp_path):
    s = Slave(dist / "VisyncAgent.fmu", tmp_path, "agentS")
    s.init(agent_params())
    f = [0.1 * k - 0.35 for k in range(8)]
    s.set(reals={f"f[{k + 1}]": x for k, x in enumerate(f)}, bools={"measurement_valid": True})
    t = 0.0
    for _ in range(5):
        s.fmu.doStep(t, 0.001)
        t += 0.001
    state = s.fmu.getFMUstate()
    blob = s.fmu.serializeFMUstate(state)

    def cont(x, t):
        rows = []
        for _ in range(20):
            x.fmu.doStep(t, 0.001)
            t += 0.001
            rows.append(outputs(x))
        return rows

    original = cont(s, t)
    s.fmu.setFMUstate(state)
    assert cont(s, t) == original
    s2 = Slave(dist / "VisyncAgent.fmu", tmp_path, "agentS2")
    s2.fmu.setFMUstate(s2.fmu.deSerializeFMUstate(blob))
    assert cont(s2, t) == original
    # A state of another FMU is refused.
    n = Slave(dist / "ch4_pose.fmu", tmp_path, "netS")
    expect_status(ERROR, n.fmu.deSerializeFMUstate, blob)
    assert any("not a serialised state of this FMU" in m for m in n.errors())
    for x in (s, s2, n):
        x.close()


def test_errors_are_reported_never_crash(dist, tmp_path):
    s = Slave(dist / "VisyncAgent.fmu", tmp_path, "agentE")
    fmu = s.fmu
    # Wrong call order: a step before initialisation.
    expect_status(ERROR, fmu.doStep, 0.0, 0.001)
    assert "illegal call sequence" in s.errors()[-1]
    # Out-of-range parameters are refused when set, and change nothing.
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    expect_status(ERROR, fmu.setInteger, [s.vr["law"]], [7])
    assert "law = 7" in s.errors()[-1]
    expect_status(ERROR, fmu.setReal, [s.vr["k_c"]], [-1.0])
    assert "below its minimum" in s.errors()[-1]
    expect_status(ERROR, fmu.setReal, [s.vr["V[1]"]], [1.0])
    assert "output" in s.errors()[-1]
    # Null pointers.
    expect_status(ERROR, fmu.fmi2GetReal, fmu.component, None, 3, None)
    assert "null pointer" in s.errors()[-1]
    expect_status(ERROR, fmu.fmi2DoStep, None, 0.0, 0.001, 1)
    expect_status(ERROR, fmu.fmi2GetFMUstate, fmu.component, None)
    # Bad parameters found at initialisation: zero gain, collinear points.
    s.set(agent_params())
    s.set(reals={"k_c": 0.0})
    expect_status(ERROR, fmu.exitInitializationMode)
    assert "k_c" in s.errors()[-1] and "positive" in s.errors()[-1]
    # The instance is in Error now: stepping is refused; reset recovers.
    expect_status(ERROR, fmu.doStep, 0.0, 0.001)
    fmu.reset()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    s.set(agent_params())
    for k in range(4):
        s.set(reals={f"point[{k + 1}].x": float(k), f"point[{k + 1}].y": 0.0, f"point[{k + 1}].z": 0.0})
    expect_status(ERROR, fmu.exitInitializationMode)
    assert "collinear" in s.errors()[-1]
    fmu.reset()
    s.init(agent_params())
    # NaN input: discarded, the previous value kept, the instance usable.
    expect_status(DISCARD, fmu.setReal, [s.vr["f[1]"]], [float("nan")])
    assert "finite" in s.errors()[-1]
    assert fmu.getReal([s.vr["f[1]"]]) == [0.0]
    # Parameters are fixed after initialisation; time must match.
    expect_status(ERROR, fmu.setReal, [s.vr["k_e"]], [3.0])
    expect_status(ERROR, fmu.doStep, 1.0, 0.001)
    assert "FMU is at t = 0" in s.errors()[-1]
    expect_status(ERROR, fmu.doStep, 0.0, -0.001)
    fmu.doStep(0.0, 0.001)
    expect_status(ERROR, fmu.fmi2SetDebugLogging, fmu.component, 1, 1,
                  (ctypes.c_char_p * 1)(b"noSuchCategory"))
    s.close()

    # Network FMU: step sizes that are not multiples of h, wrong GUID.
    n = Slave(dist / "ch4_pose.fmu", tmp_path, "netE")
    n.init()
    expect_status(ERROR, n.fmu.doStep, 0.0, 0.0015)
    assert "integer multiple" in n.errors()[-1]
    expect_status(DISCARD, n.fmu.setReal, [n.vr["leader.V[2]"]], [float("inf")])
    n.fmu.doStep(0.0, 0.002)
    n.close()
    bad = "{00000000-1111-2222-3333-444444444444}"
    with pytest.raises(Exception, match="Failed to instantiate"):
        Slave(dist / "ch4_pose.fmu", tmp_path, "netG", guid=bad)
    assert any("GUID mismatch" in m for _, _, m in Slave.last_messages)


def fingerprint(s, spec):
    """`final_state_sha256` from the network FMU's outputs: true poses, then
    the estimates (edge order), each as p then R row-major, little-endian f64."""
    names = []
    for b in range(1, len(spec["bodies"]) + 1):
        names += [f"body{b}.p[{c}]" for c in (1, 2, 3)]
        names += [f"body{b}.R[{r},{c}]" for r in (1, 2, 3) for c in (1, 2, 3)]
    for e in range(1, len(spec["edges"]) + 1):
        names += [f"edge[{e}].estimate.p[{c}]" for c in (1, 2, 3)]
        names += [f"edge[{e}].estimate.R[{r},{c}]" for r in (1, 2, 3) for c in (1, 2, 3)]
    return hashlib.sha256(struct.pack(f"<{len(names)}d", *s.get(names))).hexdigest()


def test_fault_inputs_mid_run_equal_the_campaign_events(dist, summary, tmp_path):
    """Drop edge 3→2 and raise the pixel noise mid-run through the FMU's
    inputs: the final state is the one `visync campaign` reaches on the
    inproc backend with the same events at the same steps."""
    spec, _ = load_ch4()
    h = spec["h"]
    steps = round(spec["duration"] / h)
    drop, noise = 1000, 2000
    campaign = tmp_path / "c.toml"
    campaign.write_text(
        f'name = "fmu_inputs"\nscenario = "{SCENARIO}"\n'
        '[[cases]]\nname = "inproc"\nbackend = "inproc"\n'
        f'[[cases.events]]\nkind = "drop_edge"\nstep = {drop}\nedge = [3, 2]\n'
        f'[[cases.events]]\nkind = "pixel_noise"\nstep = {noise}\nstd = 0.001\n'
    )
    subprocess.run([VISYNC, "campaign", campaign, "--out", tmp_path / "out"], check=True)
    want = json.loads((tmp_path / "out" / "inproc" / "summary.json").read_text())

    s = Slave(dist / "ch4_pose.fmu", tmp_path, "netF")
    s.init()
    # Edge 2 of the FMU (1-based, observer order) is 3 → 2.
    assert "Body 3 sees body 2" in next(
        v.description for v in s.md.modelVariables if v.name == "edge[2].dropped"
    )
    measured = s.vr["edge[2].measured"]
    for k in range(steps):
        if k == drop:
            assert s.fmu.getBoolean([measured]) == [True]
            s.set(bools={"edge[2].dropped": True})
            # The outputs at t_k preview step k: its frame is already invalid.
            assert s.fmu.getBoolean([measured]) == [False]
        if k == noise:
            s.set(reals={"noise.pixel_std": 0.001})
        s.fmu.doStep(k * h, h)
    assert s.fmu.getBoolean([measured]) == [False]
    got = fingerprint(s, spec)
    assert got == want["final_state_sha256"]
    # The inputs changed the run: without them it ends where `visync run` does.
    assert got != summary["final_state_sha256"]
    assert want["edges"][1]["unmeasured_steps"] == steps - drop
    assert s.errors() == []
    s.close()

    plain = Slave(dist / "ch4_pose.fmu", tmp_path, "netP")
    plain.init()
    for k in range(steps):
        plain.fmu.doStep(k * h, h)
    assert fingerprint(plain, spec) == summary["final_state_sha256"]
    plain.close()
