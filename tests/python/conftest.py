"""Shared fixtures: where the built binaries are (`VISYNC_TARGET_DIR`)."""
import os
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


def target_dir() -> pathlib.Path:
    return pathlib.Path(os.environ.get("VISYNC_TARGET_DIR", ROOT / "target")).resolve()


@pytest.fixture(scope="session")
def visync_bin() -> pathlib.Path:
    exe = target_dir() / "release" / "visync"
    if not exe.exists():
        pytest.fail(f"{exe} missing: run `cargo build --release --workspace` first")
    return exe


@pytest.fixture(scope="session")
def models() -> pathlib.Path:
    return ROOT / "models"


@pytest.fixture(scope="session")
def fmu_binaries():
    """`visync` and the FMU library: a missing one fails the tests that
    use this fixture (never a silent skip)."""
    release = target_dir() / "release"
    missing = [str(p) for p in (release / "visync", release / "libvisync_fmu.so") if not p.exists()]
    if missing:
        pytest.fail(f"{', '.join(missing)} missing: run `cargo build --release --workspace` first")
