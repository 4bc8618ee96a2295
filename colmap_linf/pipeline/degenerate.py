"""Degenerate geometry: what a component's camera layout allows, and why nothing could be solved.

* All camera centres of a component in one place (pure rotation): translations
  and point depths are unidentifiable; the component is left as it is.
* Centres on one line (a straight camera path): translations are still
  identifiable (points off the line fix them); reported only.
* Points seen twice in the same image: legal, kept (two measurements of one
  ray), counted in the report.
"""

from __future__ import annotations

import numpy as np

from ..scene import Scene

COINCIDENT_RATIO = 1e-4  # centre spread / median point depth below this: the centres coincide
COLLINEAR_RATIO = 1e-3  # second singular value / first below this: the centres lie on a line


def camera_layout(centres: np.ndarray, scale: float) -> str:
    """'coincident', 'collinear', 'planar' or 'general' for (F, 3) centres at scene ``scale``."""
    if len(centres) < 2:
        return "coincident"
    sv = np.linalg.svd(centres - centres.mean(axis=0), compute_uv=False)
    if not np.all(np.isfinite(sv)) or sv[0] <= COINCIDENT_RATIO * max(scale, 1e-300) * np.sqrt(len(centres)):
        return "coincident"
    if sv[1] <= COLLINEAR_RATIO * sv[0]:
        return "collinear"
    if sv[2] <= COLLINEAR_RATIO * sv[0]:
        return "planar"
    return "general"


def scene_scale(scene: Scene) -> float:
    """Median distance from a camera to the points it observes (input poses)."""
    C = scene.image_centers()[scene.obs_image]
    dist = np.linalg.norm(scene.points[scene.obs_point] - C, axis=1)
    dist = dist[np.isfinite(dist)]
    return float(np.median(dist)) if len(dist) else 1.0


def repeated_in_image(scene: Scene) -> int:
    """Observations of a point in an image that already observes it (second and later)."""
    key = np.sort(scene.obs_point.astype(np.int64) * max(scene.num_images, 1) + scene.obs_image)
    # sort and compare neighbours: np.unique's hash path took 0.4-0.7 s for 1M distinct keys (numpy 2.4), this 0.02 s
    return int(np.count_nonzero(key[1:] == key[:-1]))


def frames_without_observations(scene: Scene, obs_mask: np.ndarray | None = None) -> np.ndarray:
    """(F,) bool: frames none of whose images has an observation (in ``obs_mask``)."""
    mask = np.ones(scene.num_observations, bool) if obs_mask is None else obs_mask
    seen = np.zeros(scene.num_frames, bool)
    seen[scene.obs_frame[mask]] = True
    return ~seen


def why_nothing_solvable(scene: Scene, far: np.ndarray, min_angle_deg: float, components: list) -> str:
    """One line that says why no component could be re-estimated."""
    if camera_layout(scene.frame_centers(), scene_scale(scene)) == "coincident":
        return ("all camera centres coincide (pure rotation): translations and point depths are unidentifiable; "
                "nothing to re-estimate")
    if far.all():
        return (f"every 3D point has a triangulation angle below {min_angle_deg:g} deg (points near infinity or "
                f"too small a baseline): lower --min-tri-angle to use them")
    reasons = sorted({str(c.get("status", "")) for c in components})
    return "no component could be re-estimated: " + "; ".join(reasons)
