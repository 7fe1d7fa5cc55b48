"""Body FMUs and the SSP export, driven by fmpy.

`visync fmu ssp` writes one FMU per body wired by the visibility graph;
fmpy validates the SSD against the SSP 1.0 schema and runs it with its own
master (`simulate_ssp`, Jacobi: every component steps, then all connections
are applied). A Python Jacobi master over per-body FMUs, written from
docs/fmu.md, must give `visync run`'s `final_state_sha256` bit for bit.
"""

import hashlib
import json
import math
import pathlib
import re
import struct
import subprocess
import zipfile

import pytest
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.ssp.simulation import simulate_ssp
from fmpy.ssp.ssd import read_ssd
from fmpy.validation import validate_fmu

from conftest import ROOT, target_dir

TARGET = target_dir()
VISYNC = TARGET / "release" / "visync"
LIBRARY = TARGET / "release" / "libvisync_fmu.so"

# A missing binary fails every test of this file (conftest's fixture).
pytestmark = pytest.mark.usefixtures("fmu_binaries")

POSE = [f"p[{c}]" for c in (1, 2, 3)] + [f"R[{a},{b}]" for a in (1, 2, 3) for b in (1, 2, 3)]


def scenario(tmp, name, duration=None):
    """A model file, optionally shortened (the first steps of a run do not
    depend on its duration)."""
    text = (ROOT / "models" / f"{name}.toml").read_text()
    if duration is not None:
        text = re.sub(r"(?m)^duration = .*$", f"duration = {duration}", text, count=1)
    path = tmp / f"{name}.toml"
    path.write_text(text)
    return path


def run(path, out):
    subprocess.run([VISYNC, "run", path, "--out", out, "--no-plots"], check=True,
                   stdout=subprocess.DEVNULL)
    return json.loads((out / "summary.json").read_text())


def edges(path):
    """(observer id, target id) in the core's edge order (sorted by observer,
    then file order) and the body ids in file order."""
    import tomllib

    spec = tomllib.loads(path.read_text())
    ids = [b["id"] for b in spec["bodies"]]
    es = sorted(((e["observer"], e["target"]) for e in spec["edges"]),
                key=lambda e: ids.index(e[0]))
    return ids, es


def digest(values):
    return hashlib.sha256(struct.pack(f"<{len(values)}d", *values)).hexdigest()


@pytest.fixture(scope="module")
def ch4(tmp_path_factory):
    d = tmp_path_factory.mktemp("ssp_ch4")
    path = scenario(d, "ch4_pose")
    subprocess.run([VISYNC, "fmu", "ssp", path, "--out", d / "ch4.ssp"], check=True)
    return d, path, run(path, d / "run")


def test_ssd_validates_and_wires_the_visibility_graph(ch4):
    d, path, _ = ch4
    ssd = read_ssd(d / "ch4.ssp", validate=True)
    ids, es = edges(path)
    assert [c.name for c in ssd.system.elements] == [f"body{i}" for i in ids]
    got = {(c.startElement, c.startConnector, c.endElement, c.endConnector)
           for c in ssd.system.connections}
    want = {(f"body{j}", n, f"body{i}", f"target[{j}].{n}") for i, j in es for n in POSE}
    assert got == want
    # Every body FMU inside passes fmpy's modelDescription validation.
    with zipfile.ZipFile(d / "ch4.ssp") as z:
        z.extractall(d / "unzipped")
    for i in ids:
        assert validate_fmu(str(d / "unzipped" / "resources" / f"body{i}.fmu")) == []


def final_digest(rows, k, ids, es):
    """`final_state_sha256` from row k of a simulate_ssp result."""
    row = rows[k]
    vals = [float(row[f"body{i}.{n}"]) for i in ids for n in POSE]
    for i, j in es:
        vals += [float(row[f"body{i}.target[{j}].estimate.{n}"]) for n in POSE]
    return digest(vals)


@pytest.mark.parametrize("name,duration", [("ch4_pose", None), ("ch3_attitude_gain_a", 3.0)])
def test_fmpy_simulate_ssp_gives_visync_run_final_state(tmp_path, name, duration):
    path = scenario(tmp_path, name, duration)
    summary = run(path, tmp_path / "run")
    subprocess.run([VISYNC, "fmu", "ssp", path, "--out", tmp_path / "s.ssp"], check=True)
    h = 1e-3
    steps = round(summary["duration_s"] / h)
    rows = simulate_ssp(str(tmp_path / "s.ssp"), stop_time=summary["duration_s"], step_size=h)
    # Row k holds the connector values after the step from t_k.
    assert abs(rows[steps - 1]["time"] - (steps - 1) * h) < 1e-9
    ids, es = edges(path)
    assert final_digest(rows, steps - 1, ids, es) == summary["final_state_sha256"]


class Body:
    """One body FMU, driven as docs/fmu.md says."""

    def __init__(self, fmu, tmp):
        self.md = read_model_description(fmu)
        d = tmp / pathlib.Path(fmu).stem
        with zipfile.ZipFile(fmu) as z:
            z.extractall(d)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=str(d),
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName=self.md.coSimulation.modelIdentifier)
        self.fmu.instantiate()
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def get(self, names):
        return self.fmu.getReal([self.vr[n] for n in names])

    def set(self, names, values):
        self.fmu.setReal([self.vr[n] for n in names], values)


def test_python_jacobi_master_over_body_fmus_gives_the_digest(ch4, tmp_path):
    d, path, summary = ch4
    ids, es = edges(path)
    bodies = {}
    for i in ids:
        out = tmp_path / f"body{i}.fmu"
        subprocess.run([VISYNC, "fmu", "body", path, "--body", str(i), "--out", out],
                       check=True, stdout=subprocess.DEVNULL)
        bodies[i] = Body(out, tmp_path)
    seen = {i: [j for o, j in es if o == i] for i in ids}
    h = 1e-3
    for k in range(round(summary["duration_s"] / h)):
        poses = {i: b.get(POSE) for i, b in bodies.items()}  # outputs at t_k
        for i, b in bodies.items():
            for j in seen[i]:
                b.set([f"target[{j}].{n}" for n in POSE], poses[j])
        for b in bodies.values():
            b.fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
    vals = [x for i in ids for x in bodies[i].get(POSE)]
    for i, j in es:
        vals += bodies[i].get([f"target[{j}].estimate.{n}" for n in POSE])
    assert digest(vals) == summary["final_state_sha256"]
    for b in bodies.values():
        b.fmu.terminate()
        b.fmu.freeInstance()


def test_one_body_as_visync_agent_and_a_python_plant(ch4, tmp_path):
    """ch4_pose with body 3 (sees 2, seen by 5) swapped for `VisyncAgent`
    (its observer and law) and a plant and camera written here from
    docs/fmu.md and design.md §5; the other bodies stay body FMUs under the
    Jacobi master.

    Bit-identity with `visync run` is impossible for what the swap reaches:
    the image f(k) (the panoramic projection (2.8)) and the plant's
    exp(h V)^ are computed here by numpy, in another order of floating-point
    operations than the core's nalgebra (matrix products, norms, `hypot`),
    so body 3's pose and image differ from the core's in the last bits from
    the first step on, and body 5, which sees body 3, inherits that. The
    nearest exact property: bodies 1, 2 and 4 do not see body 3, directly
    or through others, so their final poses stay bit for bit `visync run`'s;
    bodies 3 and 5 agree within 1e-9.
    """
    from test_fmu import Slave as AgentSlave
    from test_fmu import compose, exp_se3, exp_so3, inv_compose, log_so3, panoramic
    import numpy as np
    import tomllib

    d, path, summary = ch4
    spec = tomllib.loads(path.read_text())
    ids, es = edges(path)
    swapped, seen_target = 3, 2
    assert [j for o, j in es if o == swapped] == [seen_target]
    h = spec["h"]
    steps = round(spec["duration"] / h)
    cam = spec["defaults"]["camera"]
    lam, a, b = cam["lambda"], cam["a"], cam["b"]
    g_is = (np.eye(3), np.array([0.0, 0.0, 2.0 * math.hypot(a, b)]))  # mirror mount
    points = [np.array(p) for p in spec["defaults"]["features"]]
    spec3 = next(x for x in spec["bodies"] if x["id"] == swapped)
    edge = next(e for e in spec["edges"] if e["observer"] == swapped)

    bodies = {}
    for i in ids:
        if i == swapped:
            continue
        out = tmp_path / f"body{i}.fmu"
        subprocess.run([VISYNC, "fmu", "body", path, "--body", str(i), "--out", out],
                       check=True, stdout=subprocess.DEVNULL)
        bodies[i] = Body(out, tmp_path)

    def pose_of(vals):
        return np.array(vals[3:]).reshape(3, 3), np.array(vals[:3])

    def flat(g):
        return list(g[1]) + list(g[0].reshape(-1))

    # Body 3: its plant here, its observer and law in VisyncAgent.
    initial = {x["id"]: (exp_so3(np.array(x.get("rotation", [0.0, 0.0, 0.0]))),
                         np.array(x["position"], float)) for x in spec["bodies"]}
    g3 = initial[swapped]

    def relative(g_wj):  # g_sj = g_is⁻¹ g_w3⁻¹ g_wj
        return inv_compose(g_is, inv_compose(g3, g_wj))

    subprocess.run([VISYNC, "fmu", "agent", "--out", tmp_path / "VisyncAgent.fmu"],
                   check=True, stdout=subprocess.DEVNULL)
    agent = AgentSlave(tmp_path / "VisyncAgent.fmu", tmp_path, name="agent3")
    R0, p0 = relative(initial[seen_target])  # observer_start = "truth"
    r0 = log_so3(R0)
    reals = {"camera.lambda": lam, "camera.a": a, "camera.b": b,
             "k_c": spec3["gains"]["k_c"], "k_e": spec3["gains"]["k_e"]}
    for c in range(3):
        reals[f"d[{c + 1}]"] = edge["d"][c]
        reals[f"estimate0.p[{c + 1}]"] = p0[c]
        reals[f"estimate0.r[{c + 1}]"] = r0[c]
    for c in range(6):
        reals[f"V_d[{c + 1}]"] = spec["law"]["v_d"][c]
    for n, pt in enumerate(points):
        for c, axis in enumerate("xyz"):
            reals[f"point[{n + 1}].{axis}"] = pt[c]
    agent.init(reals, ints={"law": 2, "camera.model": 2, "n_points": len(points)},
               bools={"feedforward": spec["law"].get("feedforward", True)})
    agent.fmu.setBoolean([agent.vr["measurement_valid"]], [True])
    f_vr = [agent.vr[f"f[{c + 1}]"] for c in range(2 * len(points))]
    v_vr = [agent.vr[f"V[{c + 1}]"] for c in range(6)]

    seen = {i: [j for o, j in es if o == i] for i in bodies}
    for k in range(steps):
        t = k * h
        poses = {i: bd.get(POSE) for i, bd in bodies.items()}  # outputs at t_k
        poses[swapped] = flat(g3)
        for i, bd in bodies.items():
            for j in seen[i]:
                bd.set([f"target[{j}].{n}" for n in POSE], poses[j])
        R, p = relative(pose_of(poses[seen_target]))
        agent.fmu.setReal(f_vr, [c for pt in points for c in panoramic(R @ pt + p, lam, a, b)])
        agent.fmu.doStep(t, h)
        for bd in bodies.values():
            bd.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
        g3 = compose(g3, exp_se3(np.array(agent.fmu.getReal(v_vr)) * h))  # design.md §5 step 4

    final = {b["id"]: b for b in summary["bodies"]}
    for i, bd in bodies.items():
        p, r = bd.get(POSE[:3]), bd.get(["r[1]", "r[2]", "r[3]"])
        if i in (1, 2, 4):  # unreachable from body 3: exact
            assert p == final[i]["position"] and r == final[i]["rotation_vector"], i
        else:
            assert np.max(np.abs(np.array(p) - final[i]["position"])) <= 1e-9, i
            assert np.max(np.abs(np.array(r) - final[i]["rotation_vector"])) <= 1e-9, i
    assert np.max(np.abs(g3[1] - final[swapped]["position"])) <= 1e-9
    assert np.max(np.abs(log_so3(g3[0]) - final[swapped]["rotation_vector"])) <= 1e-9
    assert agent.errors() == []
    agent.close()
    for bd in bodies.values():
        bd.fmu.terminate()
        bd.fmu.freeInstance()
