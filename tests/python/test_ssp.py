"""Body FMUs and the SSP export, driven by fmpy.

`visync fmu ssp` writes one FMU per body wired by the visibility graph;
fmpy validates the SSD against the SSP 1.0 schema and runs it with its own
master (`simulate_ssp`, Jacobi: every component steps, then all connections
are applied). A Python Jacobi master over per-body FMUs, written from
docs/fmu.md, must give `visync run`'s `final_state_sha256` bit for bit.
"""

import hashlib
import json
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

pytestmark = pytest.mark.skipif(
    not (VISYNC.exists() and LIBRARY.exists()),
    reason=f"build first: cargo build --release -p visync -p visync-fmu ({VISYNC}, {LIBRARY})",
)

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
