"""Structural validation of COLMAP models, before and after pycolmap reads them.

Two layers:

* :func:`check_binary_model` walks the ``.bin`` files with numpy *before*
  pycolmap sees them. pycolmap trusts the counts in the files: a truncated or
  garbled ``points3D.bin`` makes it allocate huge vectors (``std::bad_alloc``),
  a truncated ``cameras.bin`` is read silently as a camera with all-zero
  parameters, and duplicate ids end in a cryptic failed check. Here every count
  is checked against the bytes that are left, every id against its type's range
  *before* it is converted (camera, image, rig and frame ids are uint32 with the
  largest value COLMAP's invalid id; 3D point ids uint64 but below 2^63 - 1,
  since they are held as int64; the image ids of frames below 2^32 - 1; sensor
  types camera or IMU) and against the ids it refers to, and every number for
  finiteness, so that a bad file gives one clear
  :class:`~colmap_linf.errors.InputError` line and pycolmap is never asked to
  read it.
* :func:`validate_cameras_and_poses` and :func:`validate_observations` check a
  ``pycolmap.Reconstruction`` already in memory (text models, or models built
  in code): cameras, poses, and that the observations the images claim are
  exactly the points' tracks.

The binary walk has one Python step per camera, rig, frame, image and 3D
point (the records have variable length); the 2D points and track elements
inside them are read as numpy blocks.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from .native import get_pycolmap

INVALID_ID64 = np.uint64(2**64 - 1)  # kInvalidPoint3DId
INVALID_ID32 = 2**32 - 1  # kInvalidCameraId / kInvalidImageId / kInvalidRigId / kInvalidFrameId
MAX_POINT3D_ID = 2**63 - 2  # point3D ids are uint64 in COLMAP, but int64 here and for pybind: below 2^63 - 1
SENSOR_TYPES = (0, 1)  # pycolmap.SensorType CAMERA, IMU (INVALID = -1 is no sensor)
_POINT2D = np.dtype([("x", "<f8"), ("y", "<f8"), ("p", "<u8")])


def _camera_models() -> dict[int, tuple[str, int, tuple[int, ...]]]:
    """model id -> (name, number of parameters, focal length parameter indices), from pycolmap."""
    pycolmap = get_pycolmap()
    table = {}
    for model in pycolmap.CameraModelId.__members__.values():
        if int(model) < 0:
            continue
        cam = pycolmap.Camera.create_from_model_id(1, model, 1.0, 1, 1)
        table[int(model)] = (model.name, len(cam.params), tuple(cam.focal_length_idxs()))
    return table


class _Reader:
    """A cursor over the bytes of one file; every read checks what is left."""

    def __init__(self, path: Path):
        self.path = path
        self.buf = path.read_bytes()
        self.pos = 0

    @property
    def left(self) -> int:
        return len(self.buf) - self.pos

    def fail(self, what: str):
        raise InputError(f"{str(self.path)!r} is truncated or corrupt: {what} (offset {self.pos} of "
                         f"{len(self.buf)} bytes)")

    def need(self, n: int, what: str) -> None:
        if n < 0 or n > self.left:
            self.fail(f"{what} needs {n} bytes, {self.left} left")

    def unpack(self, st: struct.Struct, what: str):
        self.need(st.size, what)
        out = st.unpack_from(self.buf, self.pos)
        self.pos += st.size
        return out

    def count(self, min_record: int, what: str) -> int:
        (n,) = self.unpack(struct.Struct("<Q"), f"the number of {what}")
        if n * min_record > self.left:
            self.fail(f"it claims {n} {what} but only {self.left} bytes follow")
        return int(n)

    def array(self, dtype: np.dtype, n: int, what: str) -> np.ndarray:
        self.need(n * dtype.itemsize, what)
        a = np.frombuffer(self.buf, dtype=dtype, count=n, offset=self.pos)
        self.pos += n * dtype.itemsize
        return a

    def finish(self) -> None:
        if self.left:
            self.fail(f"{self.left} unexpected bytes after the last record")


def _out_of_range(path: Path, what: str, values: np.ndarray, bad: np.ndarray, allowed: str, where=None) -> None:
    """Refuse the first ``values[bad]`` (as read, before any conversion): one line naming the file and the field.

    ``where(k)`` names the record of value ``k`` (default: its index in the file).
    """
    if bad.any():
        k = int(np.argmax(bad))
        at = where(k) if where is not None else f"record {k}"
        raise InputError(f"{str(path)!r} is corrupt: {what} {int(values[k])} ({at}) is out of range: {allowed} "
                         f"({int(bad.sum())} out of range)")


def _duplicates(ids: np.ndarray, what: str, path: Path) -> None:
    u, c = np.unique(ids, return_counts=True)
    if (c > 1).any():
        raise InputError(f"{str(path)!r}: duplicate {what} id {int(u[c > 1][0])} ({int((c > 1).sum())} duplicated)")


def _finite_pose(q: np.ndarray, t: np.ndarray, what: str, ids: np.ndarray, path: Path) -> None:
    bad = ~(np.all(np.isfinite(q), axis=1) & np.all(np.isfinite(t), axis=1))
    if bad.any():
        raise InputError(f"{str(path)!r}: {what} {int(ids[bad][0])} has a non-finite pose")
    norm = np.linalg.norm(q, axis=1)
    bad = ~(norm > 1e-6)
    if bad.any():
        raise InputError(f"{str(path)!r}: {what} {int(ids[bad][0])} has a zero rotation quaternion")


QUATERNION_TOLERANCE = 1e-4  # | |q| - 1 | above this: not a rotation (a corrupt pose), refused


def _unit_quaternions(q: np.ndarray, what: str, ids: np.ndarray, path) -> None:
    """pycolmap does not normalize quaternions on read; a non-unit one gives a non-orthogonal matrix."""
    off = np.abs(np.linalg.norm(q, axis=1) - 1.0)
    bad = ~(off <= QUATERNION_TOLERANCE)
    if bad.any():
        k = int(np.argmax(bad))
        where = f"{str(path)!r}: " if path is not None else ""
        raise InputError(f"{where}{what} {int(ids[k])} has a rotation quaternion of norm "
                         f"{np.linalg.norm(q[k]):.6g}, not a rotation (corrupt pose?)")


@dataclass
class BinaryModelSummary:
    """What the structural walk found (counts only; the model is read by pycolmap)."""

    cameras: int
    images: int
    points3D: int
    observations: int
    frames: int | None = None  # None in the legacy 3-file layout
    rigs: int | None = None


def _read_cameras(path: Path, models) -> tuple[np.ndarray, list]:
    r = _Reader(path)
    n = r.count(24, "cameras")
    head = struct.Struct("<IiQQ")
    ids = np.empty(n, np.int64)
    for k in range(n):
        cam_id, model, width, height = r.unpack(head, f"camera {k}")
        if cam_id == INVALID_ID32:
            _out_of_range(path, "camera_id", np.array([cam_id]), np.array([True]),
                          "the largest uint32 is COLMAP's invalid camera id", lambda _, k=k: f"record {k}")
        if model not in models:
            r.fail(f"camera {cam_id} has the unknown camera model id {model}")
        name, num_params, focal_idx = models[model]
        params = r.array(np.dtype("<f8"), num_params, f"the {num_params} parameters of camera {cam_id}")
        if not np.all(np.isfinite(params)):
            raise InputError(f"{str(path)!r}: camera {cam_id} ({name}) has non-finite parameters")
        if any(not params[i] > 0 for i in focal_idx):
            raise InputError(f"{str(path)!r}: camera {cam_id} ({name}) has a zero or negative focal length "
                             f"{params[list(focal_idx)].tolist()}")
        if width == 0 or height == 0:
            raise InputError(f"{str(path)!r}: camera {cam_id} has a zero image size {width}x{height}")
        ids[k] = cam_id
    r.finish()
    _duplicates(ids, "camera", path)
    return ids


def _read_rigs(path: Path, camera_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rig ids, and the (rig id, sensor type, sensor id) of every sensor."""
    r = _Reader(path)
    n = r.count(8, "rigs")
    ids = np.empty(n, np.int64)
    sensors = []  # (rig id, sensor type, sensor id) of every sensor
    for k in range(n):
        rig_id, num_sensors = r.unpack(struct.Struct("<II"), f"rig {k}")
        if num_sensors > 0 and 8 + 9 * (num_sensors - 1) > r.left:
            r.fail(f"rig {rig_id} claims {num_sensors} sensors but only {r.left} bytes follow")
        if num_sensors > 0:
            sensors.append((rig_id, *r.unpack(struct.Struct("<iI"), f"the reference sensor of rig {rig_id}")))
        for _ in range(max(int(num_sensors) - 1, 0)):
            s_type, s_id, has_pose = r.unpack(struct.Struct("<iIB"), f"a sensor of rig {rig_id}")
            sensors.append((rig_id, s_type, s_id))
            if has_pose:
                pose = np.array(r.unpack(struct.Struct("<7d"), f"a sensor pose of rig {rig_id}"))
                _finite_pose(pose[None, :4], pose[None, 4:], "rig", np.array([rig_id]), path)
                _unit_quaternions(pose[None, :4], "sensor pose of rig", np.array([rig_id]), path)
        ids[k] = rig_id
    r.finish()
    _out_of_range(path, "rig_id", ids, ids == INVALID_ID32, "the largest uint32 is COLMAP's invalid rig id")
    _duplicates(ids, "rig", path)
    s = np.array(sensors, np.int64).reshape(-1, 3)
    bad = ~np.isin(s[:, 1], SENSOR_TYPES)
    if bad.any():
        b = s[bad][0]
        raise InputError(f"{str(path)!r} is corrupt: rig {b[0]} has a sensor of the unknown sensor type {b[1]} "
                         f"(0 = camera, 1 = IMU)")
    cams = s[s[:, 1] == 0]
    missing = ~np.isin(cams[:, 2], camera_ids)
    if missing.any():
        b = cams[missing][0]
        raise InputError(f"{str(path)!r}: rig {b[0]} has the sensor camera {b[2]}, which is not in cameras.bin")
    return ids, s


def _sensor_keys(rig_index: np.ndarray, sensor_type: np.ndarray, sensor_id: np.ndarray) -> np.ndarray:
    return (rig_index.astype(np.int64) << 33) | (sensor_type.astype(np.int64) << 32) | sensor_id.astype(np.int64)


def _read_frames(path: Path, rig_ids: np.ndarray, rig_sensors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Frame ids and the image ids their data ids name (sensor type camera)."""
    r = _Reader(path)
    n = r.count(68, "frames")
    head = struct.Struct("<II7dI")
    ids = np.empty(n, np.int64)
    rigs = np.empty(n, np.int64)
    poses = np.empty((n, 7))
    data_dt = np.dtype([("type", "<i4"), ("sensor", "<u4"), ("id", "<u8")])
    image_ids, data_sensors = [], []  # data_sensors: (frame index, sensor type, sensor id) of every data id
    for k in range(n):
        vals = r.unpack(head, f"frame {k}")
        ids[k], rigs[k], poses[k] = vals[0], vals[1], vals[2:9]
        data = r.array(data_dt, int(vals[9]), f"the data ids of frame {vals[0]}")
        bad = ~np.isin(data["type"], SENSOR_TYPES)
        if bad.any():
            raise InputError(f"{str(path)!r} is corrupt: frame {vals[0]} has a data id of the unknown sensor type "
                             f"{int(data['type'][bad][0])} (0 = camera, 1 = IMU)")
        data_sensors.append(np.stack([np.full(len(data), k), data["type"], data["sensor"]], axis=1))
        images = data["id"][data["type"] == 0]  # SensorType.CAMERA == 0: the data id is an image id (uint32)
        _out_of_range(path, "image id", images, images >= INVALID_ID32,
                      "image ids are uint32, the largest being COLMAP's invalid image id",
                      lambda j, f=vals[0]: f"camera data id {j} of frame {f}")
        image_ids.append(images.astype(np.int64))
    r.finish()
    _out_of_range(path, "frame_id", ids, ids == INVALID_ID32, "the largest uint32 is COLMAP's invalid frame id")
    _duplicates(ids, "frame", path)
    _finite_pose(poses[:, :4], poses[:, 4:], "frame", ids, path)
    _unit_quaternions(poses[:, :4], "frame", ids, path)
    missing = ~np.isin(rigs, rig_ids)
    if missing.any():
        raise InputError(f"{str(path)!r}: frame {int(ids[missing][0])} refers to rig {int(rigs[missing][0])}, "
                         f"which is not in rigs.bin")
    # every data id names a sensor of its frame's rig (pycolmap: "Check failed: rig.HasSensor(...)")
    order = np.argsort(rig_ids)
    have = _sensor_keys(np.searchsorted(rig_ids[order], rig_sensors[:, 0]), rig_sensors[:, 1], rig_sensors[:, 2])
    d = np.concatenate(data_sensors) if data_sensors else np.zeros((0, 3), np.int64)
    want = _sensor_keys(np.searchsorted(rig_ids[order], rigs[d[:, 0]]), d[:, 1], d[:, 2])
    bad = ~np.isin(want, have)
    if bad.any():
        k, t, sid = (int(v) for v in d[bad][0])
        raise InputError(f"{str(path)!r}: frame {int(ids[k])} has a data id of sensor {sid} "
                         f"({'camera' if t == 0 else 'IMU'}), which rig {int(rigs[k])} does not have")
    return ids, (np.concatenate(image_ids) if image_ids else np.zeros(0, np.int64))


def points2D_by_image(path: Path) -> dict:
    """image id -> (n,) ``_POINT2D`` records (x, y, point3D id ``p``) of all its 2D points, from an images.bin.

    The same walk as :func:`_read_images` (per image: id, pose, camera id, name ending in NUL, the number of
    2D points, the points), without its checks of the values; a short or long file raises InputError.
    """
    r = _Reader(path)
    n = r.count(73, "images")
    head = struct.Struct("<I7dI")
    out = {}
    for k in range(n):  # one per image
        image_id = r.unpack(head, f"image {k}")[0]
        end = r.buf.find(b"\0", r.pos)
        if end < 0:
            r.fail(f"the name of image {image_id} has no terminating zero byte")
        r.pos = end + 1
        out[int(image_id)] = r.array(_POINT2D, r.count(24, f"2D points of image {image_id}"),
                                     f"the 2D points of image {image_id}")
    r.finish()
    return out


def _read_images(path: Path, camera_ids: np.ndarray):
    """Image ids, and the (image, point2D_idx, point3D_id) triple of every observation."""
    r = _Reader(path)
    n = r.count(73, "images")
    head = struct.Struct("<I7dI")
    ids = np.empty(n, np.int64)
    cams = np.empty(n, np.int64)
    poses = np.empty((n, 7))
    num_p2d = np.empty(n, np.int64)
    obs = []
    for k in range(n):
        vals = r.unpack(head, f"image {k}")
        ids[k], poses[k], cams[k] = vals[0], vals[1:8], vals[8]
        end = r.buf.find(b"\0", r.pos)
        if end < 0:
            r.fail(f"the name of image {vals[0]} has no terminating zero byte")
        try:
            r.buf[r.pos:end].decode("utf-8")
        except UnicodeDecodeError:
            raise InputError(f"{str(path)!r}: the name of image {vals[0]} is not valid UTF-8 (corrupt file?)") from None
        r.pos = end + 1
        m = r.count(24, f"2D points of image {vals[0]}")
        pts = r.array(_POINT2D, m, f"the 2D points of image {vals[0]}")
        if not (np.all(np.isfinite(pts["x"])) and np.all(np.isfinite(pts["y"]))):
            raise InputError(f"{str(path)!r}: image {vals[0]} has non-finite 2D point (keypoint) coordinates")
        num_p2d[k] = m
        sel = np.nonzero(pts["p"] != INVALID_ID64)[0]
        _out_of_range(path, "point3D_id", pts["p"][sel], pts["p"][sel] > MAX_POINT3D_ID,
                      "3D point ids must be below 2^63 - 1, or 2^64 - 1 for none",
                      lambda j, s=sel, i=vals[0]: f"2D point {int(s[j])} of image {i}")
        if len(sel):
            obs.append(np.stack([np.full(len(sel), vals[0], np.int64), sel.astype(np.int64),
                                 pts["p"][sel].astype(np.int64)], axis=1))
    r.finish()
    _out_of_range(path, "image_id", ids, ids == INVALID_ID32, "the largest uint32 is COLMAP's invalid image id")
    _out_of_range(path, "camera_id", cams, cams == INVALID_ID32, "the largest uint32 is COLMAP's invalid camera id",
                  lambda j: f"image {int(ids[j])}")
    _duplicates(ids, "image", path)
    _finite_pose(poses[:, :4], poses[:, 4:], "image", ids, path)
    missing = ~np.isin(cams, camera_ids)
    if missing.any():
        raise InputError(f"{str(path)!r}: image {int(ids[missing][0])} refers to camera {int(cams[missing][0])}, "
                         f"which is not in cameras.bin")
    obs = np.concatenate(obs) if obs else np.zeros((0, 3), np.int64)
    return ids, num_p2d, obs, poses


def _read_points(path: Path):
    """Point ids and the (image, point2D_idx, point3D_id) triple of every track element."""
    r = _Reader(path)
    n = r.count(51, "3D points")
    head = struct.Struct("<Q3d3BdQ")
    ids = np.empty(n, np.uint64)  # as read; int64 once in range
    xyz = np.empty((n, 3))
    starts = np.empty(n, np.int64)
    lengths = np.empty(n, np.int64)
    for k in range(n):
        vals = r.unpack(head, f"3D point {k}")
        length = vals[8]
        if length * 8 > r.left:
            r.fail(f"3D point {vals[0]} claims a track of {length} elements ({8 * length} bytes), "
                   f"{r.left} bytes left")
        ids[k], xyz[k], starts[k], lengths[k] = vals[0], vals[1:4], r.pos, length
        r.pos += 8 * length
    r.finish()
    _out_of_range(path, "3D point id", ids, ids > MAX_POINT3D_ID,
                  "3D point ids must be below 2^63 - 1 (COLMAP's uint64, held as int64)")
    ids = ids.astype(np.int64)
    _duplicates(ids, "3D point", path)
    bad = ~np.all(np.isfinite(xyz), axis=1)
    if bad.any():
        raise InputError(f"{str(path)!r}: 3D point {int(ids[bad][0])} has non-finite coordinates")
    # every track element at once: 8 bytes (image id u32, point2D idx u32) each
    total = int(lengths.sum())
    owner = np.repeat(np.arange(n), lengths)
    within = np.arange(total) - np.repeat(np.cumsum(lengths) - lengths, lengths)
    at = starts[owner] + 8 * within
    raw = np.frombuffer(r.buf, np.uint8)
    elems = raw[at[:, None] + np.arange(8)].copy().view("<u4").reshape(-1, 2).astype(np.int64)
    track = np.stack([elems[:, 0], elems[:, 1], ids[owner]], axis=1) if total else np.zeros((0, 3), np.int64)
    return ids, track


def _lexsorted(a: np.ndarray) -> np.ndarray:
    """The rows of ``a`` (n, 3) in lexicographic order.

    Image ids and 2D point indices are uint32 in the files: the first two columns
    then make one uint64 key, and two sort keys do the work of three.
    """
    if not len(a):
        return a
    if a[:, :2].min() < 0 or a[:, :2].max() >= 2 ** 32:
        return a[np.lexsort(a.T[::-1])]
    key = (a[:, 0].astype(np.uint64) << np.uint64(32)) | a[:, 1].astype(np.uint64)
    return a[np.lexsort((a[:, 2], key))]


def _first_difference(a: np.ndarray, b: np.ndarray):
    """For two lexsorted (n, 3) arrays: None if equal, else (row, True if the row is in ``a`` only)."""
    n = min(len(a), len(b))
    diff = np.nonzero(np.any(a[:n] != b[:n], axis=1))[0]
    if len(diff) == 0:
        if len(a) == len(b):
            return None
        return (a[n], True) if len(a) > n else (b[n], False)
    k = int(diff[0])
    ra, rb = a[k], b[k]
    a_first = tuple(ra.tolist()) < tuple(rb.tolist())
    return (ra, True) if a_first else (rb, False)


def _check_tracks(images_path: Path, points_path: Path, image_ids, num_p2d, image_obs, point_ids, track) -> None:
    """images.bin and points3D.bin must describe the same observations."""
    # track elements -> existing images and 2D points
    order = np.argsort(image_ids)
    pos = np.searchsorted(image_ids[order], track[:, 0])
    pos = np.minimum(pos, len(image_ids) - 1) if len(image_ids) else pos
    ok = (len(image_ids) > 0) & (image_ids[order][pos] == track[:, 0]) if len(track) else np.zeros(0, bool)
    if len(track) and not ok.all():
        bad = track[~ok][0]
        raise InputError(f"images.bin and points3D.bin disagree: 3D point {bad[2]} has a track element in image "
                         f"{bad[0]}, which is not in images.bin ({int((~ok).sum())} such elements)")
    if len(track):
        n2d = num_p2d[order][pos]
        bad = track[:, 1] >= n2d
        if bad.any():
            b = track[bad][0]
            raise InputError(f"images.bin and points3D.bin disagree: 3D point {b[2]} refers to 2D point {b[1]} of "
                             f"image {b[0]}, which has only {int(n2d[bad][0])} 2D points")
    # observations claimed by images -> existing points
    missing = ~np.isin(image_obs[:, 2], point_ids)
    if missing.any():
        b = image_obs[missing][0]
        raise InputError(f"images.bin and points3D.bin disagree: image {b[0]} 2D point {b[1]} refers to 3D point "
                         f"{b[2]}, which is not in points3D.bin ({int(missing.sum())} such observations)")
    # both sides the same set of (image, point2D, point3D), no element twice
    track, image_obs = _lexsorted(track), _lexsorted(image_obs)
    twice = np.nonzero(np.all(track[1:, :2] == track[:-1, :2], axis=1))[0]
    if len(twice):
        b = track[twice[0]]
        raise InputError(f"{str(points_path)!r}: 2D point {b[1]} of image {b[0]} is in a track twice")
    found = _first_difference(track, image_obs)
    if found is not None:
        row, in_track = found
        if in_track:
            raise InputError(f"images.bin and points3D.bin disagree: 3D point {row[2]} lists image {row[0]} "
                             f"2D point {row[1]}, which images.bin does not assign to it")
        raise InputError(f"images.bin and points3D.bin disagree: image {row[0]} 2D point {row[1]} claims 3D "
                         f"point {row[2]}, whose track does not list it")


def check_binary_model(path: str | os.PathLike) -> BinaryModelSummary:
    """Walk every .bin file of a model folder; raise InputError on the first structural problem."""
    p = Path(path)
    for name in ("cameras", "images", "points3D"):
        f = p / f"{name}.bin"
        if f.stat().st_size == 0:
            raise InputError(f"{str(f)!r} is empty")
    models = _camera_models()
    camera_ids = _read_cameras(p / "cameras.bin", models)
    rigs = frames = None
    has_rigs, has_frames = (p / "rigs.bin").is_file(), (p / "frames.bin").is_file()
    if has_rigs != has_frames:
        raise InputError(f"{str(p)!r} has {'rigs.bin' if has_rigs else 'frames.bin'} but not "
                         f"{'frames.bin' if has_rigs else 'rigs.bin'}")
    image_ids, num_p2d, image_obs, image_poses = _read_images(p / "images.bin", camera_ids)
    if not has_rigs:  # legacy layout: the image poses become the frame poses
        _unit_quaternions(image_poses[:, :4], "image", image_ids, p / "images.bin")
    if has_rigs:
        rig_ids, rig_sensors = _read_rigs(p / "rigs.bin", camera_ids)
        frame_ids, frame_images = _read_frames(p / "frames.bin", rig_ids, rig_sensors)
        rigs, frames = len(rig_ids), len(frame_ids)
        missing = ~np.isin(image_ids, frame_images)
        if missing.any():
            raise InputError(f"{str(p / 'images.bin')!r}: image {int(image_ids[missing][0])} belongs to no frame "
                             f"in frames.bin")
    point_ids, track = _read_points(p / "points3D.bin")
    _check_tracks(p / "images.bin", p / "points3D.bin", image_ids, num_p2d, image_obs, point_ids, track)
    return BinaryModelSummary(len(camera_ids), len(image_ids), len(point_ids), len(track), frames, rigs)


def validate_cameras_and_poses(rec) -> None:
    """Cameras: finite parameters, positive focal lengths; registered frames: finite poses."""
    for cam in rec.cameras.values():
        params = np.asarray(cam.params, float)
        if not np.all(np.isfinite(params)):
            raise InputError(f"camera {cam.camera_id} ({cam.model.name}) has non-finite parameters")
        focal = params[list(cam.focal_length_idxs())]
        if len(focal) and not np.all(focal > 0):
            raise InputError(f"camera {cam.camera_id} ({cam.model.name}) has a zero or negative focal length "
                             f"{focal.tolist()}")
    for fid in rec.reg_frame_ids():
        pose = rec.frames[fid].rig_from_world
        if not (np.all(np.isfinite(pose.translation)) and np.all(np.isfinite(pose.rotation.quat))):
            raise InputError(f"frame {fid} has a non-finite pose")
        _unit_quaternions(np.asarray(pose.rotation.quat, float)[None], "frame", np.array([fid]), None)


def validate_observations(rec, obs_image_ids: np.ndarray, obs_point2D_idx: np.ndarray,
                          obs_point_ids: np.ndarray) -> None:
    """The observations the registered images claim must be exactly the tracks of the 3D points.

    pycolmap keeps a track element and its image's 2D point consistent when it
    adds a point, so what can still be wrong after a read is an image that
    claims a 3D point that does not exist, or one whose track does not list it
    (tracks and claims then differ in number). Checked with one call per 3D
    point (its track length); the comparison is vectorized.
    """
    point_ids = np.fromiter(rec.point3D_ids(), dtype=np.int64)
    missing = ~np.isin(obs_point_ids, point_ids)
    if missing.any():
        k = int(np.argmax(missing))
        raise InputError(f"images and points3D disagree: image {int(obs_image_ids[k])} 2D point "
                         f"{int(obs_point2D_idx[k])} refers to 3D point {int(obs_point_ids[k])}, which does not "
                         f"exist ({int(missing.sum())} such observations)")
    track_len = np.fromiter((rec.points3D[int(p)].track.length() for p in point_ids), np.int64, len(point_ids))
    order = np.argsort(point_ids)
    claims = np.bincount(np.searchsorted(point_ids[order], obs_point_ids), minlength=len(point_ids))
    diff = claims != track_len[order]
    if diff.any():
        k = int(np.argmax(diff))
        raise InputError(f"images and points3D disagree: 3D point {int(point_ids[order][k])} has a track of "
                         f"{int(track_len[order][k])} elements but {int(claims[k])} 2D points of registered images "
                         f"refer to it ({int(diff.sum())} such points)")
