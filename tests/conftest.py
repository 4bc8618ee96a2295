"""Shared fixtures: synthetic scenes with known outliers, paths to the shared data."""

from __future__ import annotations

import hashlib
import logging
import sys
from pathlib import Path

import numpy as np
import pytest

from colmap_linf.datasets.synthetic import make_scene

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # scripts/ and this checkout's package first
    sys.path.insert(0, str(ROOT))


def _find_data_dir() -> Path:
    for cand in (ROOT / ".." / "shared" / "data", Path("/work/shared/data")):
        if cand.is_dir():
            return cand.resolve()
    return ROOT / ".." / "shared" / "data"


DATA = _find_data_dir()


@pytest.fixture(scope="session")
def data_dir() -> Path:
    if not DATA.is_dir():
        pytest.skip("shared data folder not found")
    return DATA


def model_path(name: str) -> Path:
    p = DATA / name / "sparse" / "0"
    if not p.is_dir():
        pytest.skip(f"shared data {name} not available at {p}")
    return p


def tree_checksum(folder: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(Path(folder).rglob("*")):
        if f.is_file():
            h.update(str(f.relative_to(folder)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def pairs(removed: np.ndarray) -> set:
    """(image_id, point2D_idx) pairs of an (K, >=2) array."""
    return set(map(tuple, np.asarray(removed)[:, :2].tolist()))


@pytest.fixture(scope="session")
def outlier_scene():
    """10 frames, 300 points, 0.5 px noise, 10% gross outliers (>= 20 px per coordinate)."""
    return make_scene(num_frames=10, num_points=300, noise_px=0.5, outlier_ratio=0.1,
                      outlier_offset_px=20.0, seed=3)


@pytest.fixture(scope="session")
def clean_scene():
    """The same kind of scene without outliers."""
    return make_scene(num_frames=10, num_points=300, noise_px=0.5, outlier_ratio=0.0, seed=4)


@pytest.fixture(scope="session")
def rig_scene():
    """Two-camera rigs (non-trivial sensor_from_rig), OPENCV cameras, 10% outliers."""
    return make_scene(num_frames=6, num_points=250, cameras_per_rig=2, num_rigs=1, noise_px=0.5,
                      outlier_ratio=0.1, outlier_offset_px=20.0, camera_model="OPENCV", seed=5)


@pytest.fixture(autouse=True)
def _package_log_to_caplog(caplog):
    """The CLI sets the package logger not to propagate; let caplog see it anyway."""
    package = logging.getLogger("colmap_linf")
    package.addHandler(caplog.handler)
    yield
    package.removeHandler(caplog.handler)
