"""Issue 14.5: every count and id the binary walk unpacks is checked against its type's range.

The first test is the exact case a 1000-example fuzz run found (an ``OverflowError`` traceback out of
``_read_points``: a uint64 3D point id at 2^63). The parametrized ones are its siblings, one per field:
each patches one field of a small copy of a real model to a value outside what COLMAP / pycolmap can
hold (or a count larger than the bytes that follow) and expects one clean ``Error:`` line naming the
file and the field, no traceback, nothing written, the input unchanged.
"""

from __future__ import annotations

import shutil
import struct
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harden_helpers import assert_refused, crop_model, real_model, tree_checksums  # noqa: E402

from colmap_linf.cli import cli  # noqa: E402

U32_MAX = 2**32 - 1  # kInvalidCameraId / kInvalidImageId / kInvalidRigId / kInvalidFrameId
U64_MAX = 2**64 - 1


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    """The fuzzer's sources: kinect cut to 3 frames in the legacy 3-file layout, drone cut to 6 (COLMAP 4)."""
    base = tmp_path_factory.mktemp("range_sources")
    kinect = crop_model(real_model("kinect_indoor_handheld"), base / "kinect", 3, "bin")
    for name in ("rigs.bin", "frames.bin"):
        (kinect / name).unlink()
    drone = crop_model(real_model("drone_indoor_tello"), base / "drone", 6, "bin")
    return {"kinect": kinect, "drone": drone}


def refused(model: Path, tmp_path: Path, *words) -> str:
    """Run the CLI on ``model``: one ``Error:`` line with ``words``, no traceback, nothing written, input kept."""
    before = tree_checksums(model)
    out = tmp_path / "out"
    res = CliRunner().invoke(cli, ["clean", str(model), "-o", str(out)], catch_exceptions=False)
    line = assert_refused(res, out, *words)
    assert [p.name for p in tmp_path.iterdir()] == [model.name]
    assert tree_checksums(model) == before
    return line


def test_fuzz_case_point_id_at_2_63(sources, tmp_path):
    """The case found after ~860 fuzz cases: kinect_legacy_bin/points3D.bin, overwrite @980, 10 zeros + 0x80."""
    model = shutil.copytree(sources["kinect"], tmp_path / "model")
    path = model / "points3D.bin"
    b = bytearray(path.read_bytes())
    junk = b"\x00" * 10 + b"\x80"
    b[980:980 + len(junk)] = junk
    path.write_bytes(bytes(b))
    # what the junk hit: the id of the 3D point record at byte 983 is now exactly 2^63
    assert struct.unpack_from("<Q", b, 983)[0] == 2**63
    line = refused(model, tmp_path, "points3D.bin", "3D point id", str(2**63), "out of range")
    assert "record 13" in line


def _image_obs_offset(b: bytes) -> int:
    """Byte offset of the point3D_id of the first observed 2D point of the first image in images.bin."""
    pos = b.index(b"\0", 8 + 64) + 1
    (m,) = struct.unpack_from("<Q", b, pos)
    for k in range(m):
        at = pos + 8 + 24 * k + 16
        if struct.unpack_from("<Q", b, at)[0] != U64_MAX:
            return at
    raise AssertionError("first image has no observation")


def _image_num_points2D_offset(b: bytes) -> int:
    return b.index(b"\0", 8 + 64) + 1


# (source, file, offset (int or function of the bytes), struct format, value, words of the error line)
FIELDS = {
    # ids: the largest uint32 is COLMAP's invalid id; point3D ids must fit int64 (and 2^63 - 1 is refused too)
    "points3D.point3D_id=2^64-1": ("kinect", "points3D.bin", 8, "<Q", U64_MAX, ("points3D.bin", "3D point id")),
    "points3D.point3D_id=2^63-1": ("kinect", "points3D.bin", 8, "<Q", 2**63 - 1, ("points3D.bin", "3D point id")),
    "images.point3D_id=2^63+5": ("kinect", "images.bin", _image_obs_offset, "<Q", 2**63 + 5,
                                 ("images.bin", "point3D_id", str(2**63 + 5), "out of range")),
    "cameras.camera_id": ("kinect", "cameras.bin", 8, "<I", U32_MAX, ("cameras.bin", "camera_id", "out of range")),
    "images.image_id": ("kinect", "images.bin", 8, "<I", U32_MAX, ("images.bin", "image_id", "out of range")),
    "images.camera_id": ("kinect", "images.bin", 8 + 4 + 56, "<I", U32_MAX,
                         ("images.bin", "camera_id", "out of range")),
    "rigs.rig_id": ("drone", "rigs.bin", 8, "<I", U32_MAX, ("rigs.bin", "rig_id", "out of range")),
    "rigs.sensor_type": ("drone", "rigs.bin", 16, "<i", 7, ("rigs.bin", "sensor type 7")),
    "rigs.camera_sensor_id": ("drone", "rigs.bin", 20, "<I", 99, ("rigs.bin", "camera 99", "not in cameras.bin")),
    "frames.frame_id": ("drone", "frames.bin", 8, "<I", U32_MAX, ("frames.bin", "frame_id", "out of range")),
    "frames.sensor_type": ("drone", "frames.bin", 76, "<i", 7, ("frames.bin", "sensor type 7")),
    "frames.sensor_id": ("drone", "frames.bin", 80, "<I", 99, ("frames.bin", "sensor 99", "rig 1 does not have")),
    "frames.image_data_id=2^40": ("drone", "frames.bin", 84, "<Q", 2**40,
                                  ("frames.bin", "image id", str(2**40), "out of range")),
    "frames.image_data_id=2^63+157": ("drone", "frames.bin", 84, "<Q", 2**63 + 157,
                                      ("frames.bin", "image id", str(2**63 + 157), "out of range")),
    # counts: each bounded by the bytes that follow
    "cameras.count": ("kinect", "cameras.bin", 0, "<Q", U64_MAX, ("cameras.bin", "cameras", "bytes follow")),
    "images.num_points2D": ("kinect", "images.bin", _image_num_points2D_offset, "<Q", U64_MAX,
                            ("images.bin", "2D points", "bytes follow")),
    "points3D.track_length": ("kinect", "points3D.bin", 8 + 43, "<Q", U64_MAX, ("points3D.bin", "track of")),
    "rigs.num_sensors": ("drone", "rigs.bin", 12, "<I", U32_MAX, ("rigs.bin", "sensors", "bytes follow")),
    "frames.num_data_ids": ("drone", "frames.bin", 72, "<I", U32_MAX, ("frames.bin", "data ids")),
}


@pytest.mark.parametrize("field", sorted(FIELDS))
def test_field_out_of_range_refused(sources, tmp_path, field):
    src, fname, offset, fmt, value, words = FIELDS[field]
    model = shutil.copytree(sources[src], tmp_path / "model")
    path = model / fname
    b = bytearray(path.read_bytes())
    at = offset(bytes(b)) if callable(offset) else offset
    struct.pack_into(fmt, b, at, value)
    path.write_bytes(bytes(b))
    refused(model, tmp_path, *words)
