"""3D view of a model, or of a model against its cleaned version.

:func:`build_geometry` is a pure numpy function: from one or two
:class:`ModelView` records (filled by :func:`colmap_linf.colmap_io.model_view.model_view`)
it makes the points with their colours (removed points red), the camera
frustums as line sets (coloured by how far each camera centre moved), the
old-to-new lines of moved points, and a default viewpoint that looks at the
points from behind the cameras. :func:`render_snapshot` (offscreen) and
:func:`show_window` (interactive) draw it with open3d, which is imported only
inside them (the optional ``viewer`` extra).
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field

import numpy as np

from .colmap_io.model_view import ModelView
from .errors import InputError
from .log import capture_native_output, logger

REMOVED_COLOR = (1.0, 0.0, 0.0)  # removed points
# a short viridis-like ramp for the camera shift (no red in it, red means removed)
_RAMP = np.array([[0.267, 0.005, 0.329], [0.229, 0.322, 0.545], [0.128, 0.567, 0.551],
                  [0.369, 0.789, 0.383], [0.993, 0.906, 0.144]])


@dataclass
class ViewOptions:
    """Options of :func:`build_geometry`; every field has a default."""

    lines: bool = True  # draw a line from old to new position for moved points
    min_move: float = 1e-6  # a point moved if it moved more than this fraction of the scene size
    frustum_size: float = 0.0  # frustum depth in scene units; 0 = auto (frustum_fraction of the scene size)
    frustum_fraction: float = 0.08  # auto frustum depth as a fraction of the scene size
    field_of_view: float = 60.0  # vertical field of view of the default viewpoint, degrees
    aspect: float = 4 / 3  # width / height of the image the default viewpoint is fitted to
    camera_color: tuple = (0.1, 0.2, 0.7)  # frustum colour without --compare
    line_color: tuple = (0.0, 0.6, 0.9)  # colour of the old-to-new lines
    gray_colors: tuple = (0.35, 0.35, 0.35)  # used when the model stores no colours (all black)
    replace_black: bool = False  # use gray_colors when every stored colour is black


@dataclass
class ViewGeometry:
    """Everything that is drawn, as numpy arrays."""

    points: np.ndarray  # (P, 3) kept points (new positions) then removed points (old positions)
    colors: np.ndarray  # (P, 3) float in [0, 1]
    removed: np.ndarray  # (P,) bool: drawn red
    frustum_vertices: np.ndarray  # (5 I, 3): centre then 4 image corners per camera
    frustum_lines: np.ndarray  # (8 I, 2) indices into frustum_vertices
    frustum_colors: np.ndarray  # (8 I, 3)
    line_vertices: np.ndarray  # (2 M, 3) old, new position of each moved point
    line_indices: np.ndarray  # (M, 2)
    line_colors: np.ndarray  # (M, 3)
    eye: np.ndarray  # (3,) default viewpoint
    center: np.ndarray  # (3,) looked-at point
    up: np.ndarray  # (3,) screen up direction
    field_of_view: float  # degrees, vertical
    camera_shift: np.ndarray | None = None  # (I,) centre shift per camera of the drawn model (nan: not in both)
    summary: dict = field(default_factory=dict)


def colormap(t: np.ndarray) -> np.ndarray:
    """(n,) values in [0, 1] -> (n, 3) colours along the ramp."""
    t = np.clip(np.nan_to_num(np.asarray(t, float), nan=0.0), 0.0, 1.0) * (len(_RAMP) - 1)
    k = np.minimum(t.astype(int), len(_RAMP) - 2)
    w = (t - k)[:, None]
    return (1 - w) * _RAMP[k] + w * _RAMP[k + 1]


def scene_size(points: np.ndarray, centers: np.ndarray) -> float:
    """A robust size of the scene: the 5-95 percentile box diagonal of points and camera centres."""
    allp = np.concatenate([points.reshape(-1, 3), centers.reshape(-1, 3)])
    if len(allp) == 0:
        return 1.0
    lo, hi = np.percentile(allp, 5, axis=0), np.percentile(allp, 95, axis=0)
    size = float(np.linalg.norm(hi - lo))
    if not size > 0:
        size = float(np.linalg.norm(allp.max(axis=0) - allp.min(axis=0)))
    return size if size > 0 else 1.0


def frustum_depth(centers: np.ndarray, size: float, fraction: float) -> float:
    """Auto frustum depth: ``fraction`` of the scene size, but at most the median spacing of the cameras."""
    depth = fraction * size
    if len(centers) > 1:
        from scipy.spatial import cKDTree

        nearest, _ = cKDTree(centers).query(centers, k=2)
        spacing = float(np.median(nearest[:, 1]))
        if spacing > 0:
            depth = min(depth, max(0.6 * spacing, 0.005 * size))
    return depth


def frustums(view: ModelView, depth: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (5 I, 3) and line indices (8 I, 2) of one pyramid per camera."""
    n = len(view.image_ids)
    fx, fy, cx, cy = view.intrinsics.T
    w, h = view.sizes.T.astype(float)
    # corners of the image at depth 1 in camera coordinates, then scaled: the longer side spans `depth`
    us = np.stack([-cx, w - cx, w - cx, -cx], axis=1) / fx[:, None]
    vs = np.stack([-cy, -cy, h - cy, h - cy], axis=1) / fy[:, None]
    span = np.maximum(np.abs(us).max(axis=1), np.abs(vs).max(axis=1))
    scale = depth / np.maximum(span, 1e-9)
    cam = np.zeros((n, 5, 3))
    cam[:, 1:, 0] = us * scale[:, None]
    cam[:, 1:, 1] = vs * scale[:, None]
    cam[:, 1:, 2] = scale[:, None]
    # world = R^T (x - t)
    world = np.einsum("iba,ikb->ika", view.rotations, cam - view.translations[:, None, :])
    base = 5 * np.arange(n)[:, None, None]
    pattern = np.array([[0, 1], [0, 2], [0, 3], [0, 4], [1, 2], [2, 3], [3, 4], [4, 1]])
    lines = (base + pattern[None]).reshape(-1, 2)
    return world.reshape(-1, 3), lines


def default_viewpoint(points: np.ndarray, view: ModelView, fov_deg: float, aspect: float = 4 / 3,
                     elevation_deg: float = 20.0) -> tuple[np.ndarray, ...]:
    """(eye, center, up): look at the points along the cameras' mean viewing direction, from behind them.

    The direction is tilted ``elevation_deg`` downwards (seen from slightly above, so the frustums do
    not hide the points), and the eye is just far enough back that every camera and 98% of the points
    fit the field of view (vertical ``fov_deg``, width/height ``aspect``) and that every camera is in
    front of it. If the cameras look in all directions (a ring around the object), the view is from
    above (against the cameras' mean up direction).
    """
    C = view.centers()
    forward = view.rotations[:, 2, :]  # camera z axis in world coordinates: R^T e_z
    down = view.rotations[:, 1, :]
    center = np.median(points, axis=0) if len(points) else (C.mean(axis=0) if len(C) else np.zeros(3))
    d = forward.mean(axis=0) if len(C) else np.array([0.0, 0.0, 1.0])
    up = -down.mean(axis=0) if len(C) else np.array([0.0, -1.0, 0.0])
    if np.linalg.norm(up) < 1e-6:
        up = np.array([0.0, -1.0, 0.0])
    up /= np.linalg.norm(up)
    if np.linalg.norm(d) < 0.25:  # cameras all around: look down from above
        d = -up
        up = forward[0] if len(C) else np.array([1.0, 0.0, 0.0])
    else:
        d = d / np.linalg.norm(d)
        up = up - d * float(up @ d)
        if np.linalg.norm(up) > 1e-6:
            up /= np.linalg.norm(up)
            a = np.radians(elevation_deg)
            d, up = np.cos(a) * d - np.sin(a) * up, np.sin(a) * d + np.cos(a) * up
    d = d / np.linalg.norm(d)
    up = up - d * float(up @ d)
    if np.linalg.norm(up) < 1e-6:
        up = np.cross(d, [1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.cross(d, [0.0, 1.0, 0.0])
    up /= np.linalg.norm(up)
    right = np.cross(d, up)
    tv = np.tan(np.radians(fov_deg) / 2)
    th = tv * aspect

    def needed(X):  # distance from the eye to the centre that puts each X inside the view
        v = X - center
        x, y, z = v @ right, v @ up, v @ d
        return np.maximum(np.abs(x) / th, np.abs(y) / tv) - z

    need = [np.zeros(1)]
    if len(points):
        need.append(np.atleast_1d(np.percentile(needed(points), 98)))
    if len(C):
        need.append(needed(C))
        need.append(-(C - center) @ d)  # cameras in front of the eye
    dist = float(np.max(np.concatenate(need)))
    if not dist > 0:
        dist = 1.0
    return center - d * dist * 1.08, center, up


def build_geometry(model: ModelView, compare: ModelView | None = None,
                   options: ViewOptions | None = None) -> ViewGeometry:
    """The geometry to draw for ``model``, or for ``model`` (before) against ``compare`` (after).

    With ``compare``: points present in both are drawn at their new position in
    their stored colours, with a line from the old position if they moved;
    points missing from ``compare`` are drawn red at their old position; the
    frustums are ``compare``'s cameras, coloured by how far each centre moved
    (dark blue: not at all, yellow: the largest shift).
    """
    o = options or ViewOptions()
    drawn = compare if compare is not None else model
    C = drawn.centers()
    size = scene_size(model.points, model.centers())
    depth = o.frustum_size if o.frustum_size > 0 else frustum_depth(drawn.centers(), size, o.frustum_fraction)

    def colors_of(v: ModelView, sel) -> np.ndarray:
        c = v.colors[sel].astype(float) / 255.0
        if o.replace_black and len(v.colors) and not np.any(v.colors):
            c[:] = o.gray_colors
        return c

    if compare is None:
        pts, cols = model.points.copy(), colors_of(model, slice(None))
        removed = np.zeros(len(pts), bool)
        line_old = line_new = np.zeros((0, 3))
        shift = None
    else:
        in_after = np.isin(model.point_ids, compare.point_ids)
        order = np.argsort(compare.point_ids)
        pos = order[np.searchsorted(compare.point_ids, model.point_ids[in_after], sorter=order)]
        old, new = model.points[in_after], compare.points[pos]
        moved = np.linalg.norm(new - old, axis=1) > o.min_move * size
        added = ~np.isin(compare.point_ids, model.point_ids)
        pts = np.concatenate([compare.points, model.points[~in_after]])
        cols = np.concatenate([colors_of(compare, slice(None)),
                               np.tile(REMOVED_COLOR, ((~in_after).sum(), 1))])
        removed = np.concatenate([np.zeros(len(compare.points), bool), np.ones((~in_after).sum(), bool)])
        line_old, line_new = (old[moved], new[moved]) if o.lines else (np.zeros((0, 3)),) * 2
        shift = np.full(len(compare.image_ids), np.nan)
        both = np.isin(compare.image_ids, model.image_ids)
        order_m = np.argsort(model.image_ids)
        idx = order_m[np.searchsorted(model.image_ids, compare.image_ids[both], sorter=order_m)]
        shift[both] = np.linalg.norm(C[both] - model.centers()[idx], axis=1)
        summary_extra = {"points_moved": int(moved.sum()), "points_added": int(added.sum()),
                         "max_camera_shift": float(np.nanmax(shift)) if both.any() else float("nan")}

    fv, fl = frustums(drawn, depth)
    if shift is None:
        cam_col = np.tile(o.camera_color, (len(drawn.image_ids), 1))
    else:
        top = np.nanmax(shift) if np.isfinite(shift).any() else 0.0
        cam_col = colormap(shift / top if top > 0 else np.zeros_like(shift))
        cam_col[~np.isfinite(shift)] = (0.5, 0.5, 0.5)
    m = len(line_old)
    line_v = np.stack([line_old, line_new], axis=1).reshape(-1, 3) if m else np.zeros((0, 3))
    eye, center, up = default_viewpoint(pts, drawn, o.field_of_view, o.aspect)
    summary = {"points": int((~removed).sum()), "removed_points": int(removed.sum()),
               "cameras": int(len(drawn.image_ids)), "lines": int(m), "scene_size": size}
    if compare is not None:
        summary.update(summary_extra)
    return ViewGeometry(
        points=pts, colors=cols, removed=removed,
        frustum_vertices=fv, frustum_lines=fl, frustum_colors=np.repeat(cam_col, 8, axis=0),
        line_vertices=line_v, line_indices=np.arange(2 * m).reshape(-1, 2),
        line_colors=np.tile(o.line_color, (m, 1)), eye=eye, center=center, up=up,
        field_of_view=o.field_of_view, camera_shift=shift, summary=summary,
    )


# ----------------------------------------------------------------------------- open3d


def _open3d(quiet: bool = True):
    try:
        with capture_native_output(quiet):
            import open3d as o3d
    except ImportError as exc:
        raise InputError(f"the viewer needs open3d: pip install 'colmap-linf[viewer]' ({exc})") from None
    except OSError as exc:  # e.g. libusb-1.0 missing
        raise InputError(f"open3d cannot be loaded ({exc}); on Debian: apt-get install libusb-1.0-0") from None
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Info if not quiet
                                    else o3d.utility.VerbosityLevel.Error)
    return o3d


def _o3d_geometries(o3d, geom: ViewGeometry) -> dict:
    vec3, vec2 = o3d.utility.Vector3dVector, o3d.utility.Vector2iVector
    out = {}
    for name, sel in (("points", ~geom.removed), ("removed", geom.removed)):
        if sel.any():
            pc = o3d.geometry.PointCloud(vec3(np.ascontiguousarray(geom.points[sel], float)))
            pc.colors = vec3(np.ascontiguousarray(geom.colors[sel], float))
            out[name] = pc
    for name, v, l, c in (("frustums", geom.frustum_vertices, geom.frustum_lines, geom.frustum_colors),
                          ("lines", geom.line_vertices, geom.line_indices, geom.line_colors)):
        if len(l):
            ls = o3d.geometry.LineSet(vec3(np.ascontiguousarray(v, float)), vec2(np.ascontiguousarray(l, np.int32)))
            ls.colors = vec3(np.ascontiguousarray(c, float))
            out[name] = ls
    return out


def render_snapshot(geom: ViewGeometry, path, width: int = 1024, height: int = 768, point_size: float = 0.0,
                    quiet: bool = True) -> np.ndarray:
    """Render ``geom`` offscreen (no display, no GPU needed) to a PNG; returns the (H, W, 3) uint8 image."""
    o3d = _open3d(quiet)
    rendering = o3d.visualization.rendering
    ps = point_size if point_size > 0 else max(2.0, min(width, height) / 150.0)
    with capture_native_output(quiet):
        try:
            renderer = rendering.OffscreenRenderer(int(width), int(height))
        except Exception as exc:
            raise InputError(f"offscreen rendering is unavailable ({exc}); on Debian install "
                             "libvulkan1 and mesa-vulkan-drivers") from None
        scene = renderer.scene
        scene.set_background([1.0, 1.0, 1.0, 1.0])
        scene.view.set_post_processing(False)  # no tone mapping: colours as given
        for name, g in _o3d_geometries(o3d, geom).items():
            mat = rendering.MaterialRecord()
            if name in ("points", "removed"):
                mat.shader = "defaultUnlit"
                mat.point_size = float(ps * (1.6 if name == "removed" else 1.0))
            else:
                mat.shader = "unlitLine"
                mat.line_width = 1.5
            scene.add_geometry(name, g, mat)
        renderer.setup_camera(float(geom.field_of_view), geom.center.astype(np.float32),
                              geom.eye.astype(np.float32), geom.up.astype(np.float32))
        image = renderer.render_to_image()
        ok = o3d.io.write_image(str(path), image)
        pixels = np.asarray(image).copy()
        del renderer
    if not ok:
        raise InputError(f"cannot write the snapshot {str(path)!r}")
    logger.debug("snapshot %s: %dx%d", path, width, height)
    return pixels


def has_display() -> bool:
    """True when an interactive window can be opened (Linux: DISPLAY or WAYLAND_DISPLAY set)."""
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def show_window(geom: ViewGeometry, width: int = 1280, height: int = 960, title: str = "colmap-linf",
                quiet: bool = True, run: bool = True) -> np.ndarray | None:
    """An interactive open3d window; key L toggles the old-to-new lines.

    With ``run=False`` the window draws one frame, which is returned as an (H, W, 3) uint8 image,
    and closes (for tests under a virtual display).
    """
    o3d = _open3d(quiet)
    geoms = _o3d_geometries(o3d, geom)
    vis = o3d.visualization.VisualizerWithKeyCallback()
    if not vis.create_window(window_name=title, width=int(width), height=int(height)):
        raise InputError("cannot open a window (no display?): use --snapshot out.png")
    for g in geoms.values():
        vis.add_geometry(g, reset_bounding_box=True)
    opt = vis.get_render_option()
    opt.background_color = np.array([1.0, 1.0, 1.0])
    opt.point_size = 3.0
    ctr = vis.get_view_control()
    ctr.set_lookat(geom.center)
    ctr.set_front((geom.eye - geom.center) / np.linalg.norm(geom.eye - geom.center))
    ctr.set_up(geom.up)
    ctr.change_field_of_view(step=geom.field_of_view - ctr.get_field_of_view())
    state = {"lines": "lines" in geoms}

    def toggle(v):
        if "lines" not in geoms:
            return False
        if state["lines"]:
            v.remove_geometry(geoms["lines"], reset_bounding_box=False)
        else:
            v.add_geometry(geoms["lines"], reset_bounding_box=False)
        state["lines"] = not state["lines"]
        return True

    vis.register_key_callback(ord("L"), toggle)
    frame = None
    if run:
        vis.run()
    else:
        for _ in range(3):
            vis.poll_events()
            vis.update_renderer()
        frame = (np.asarray(vis.capture_screen_float_buffer(do_render=True)) * 255).round().astype(np.uint8)
    vis.destroy_window()
    return frame
