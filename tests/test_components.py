"""scene.connected_components (numpy label propagation) against scipy's csgraph on random and chain graphs."""

from types import SimpleNamespace

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components as csgraph_components

from colmap_linf.scene import connected_components


def reference(F, P, f, p):
    """The previous implementation: scipy's components of the frame-point graph, relabelled over used frames."""
    g = sp.coo_matrix((np.ones(len(f)), (f, p + F)), shape=(F + P, F + P))
    _, labels = csgraph_components(g, directed=False)
    out = labels[:F].copy()
    used = np.zeros(F, bool)
    used[f] = True
    out[~used] = -1
    uniq, out[used] = np.unique(out[used], return_inverse=True)
    return len(uniq), out


def scene(F, P, f, p):
    return SimpleNamespace(num_frames=F, num_points=P, num_observations=len(f), obs_frame=f, obs_point=p)


@pytest.mark.parametrize("seed", range(40))
def test_same_labels_as_scipy(seed):
    rng = np.random.default_rng(seed)
    F, P = int(rng.integers(1, 60)), int(rng.integers(1, 80))
    n = int(rng.integers(0, 3 * (F + P)))
    f, p = rng.integers(0, F, n), rng.integers(0, P, n)
    mask = rng.random(n) < 0.8
    count, labels = connected_components(scene(F, P, f, p), mask)
    ref_count, ref_labels = reference(F, P, f[mask], p[mask])
    assert count == ref_count
    np.testing.assert_array_equal(labels, ref_labels)


@pytest.mark.parametrize("order", ["forward", "reverse", "shuffled"])
def test_long_chains(order):
    """Paths of 500 frames (each point in two consecutive frames) plus a second chain and an isolated frame."""
    rng = np.random.default_rng(1)
    F = 1001
    perm = {"forward": np.arange(F), "reverse": np.arange(F)[::-1], "shuffled": rng.permutation(F)}[order]
    a = perm[:500]
    b = perm[500:1000]
    f = np.r_[a[:-1], a[1:], b[:-1], b[1:]]
    p = np.r_[np.arange(499), np.arange(499), 499 + np.arange(499), 499 + np.arange(499)]
    count, labels = connected_components(scene(F, 998, f, p))
    ref_count, ref_labels = reference(F, 998, f, p)
    assert count == ref_count == 2
    np.testing.assert_array_equal(labels, ref_labels)
    assert labels[perm[1000]] == -1
