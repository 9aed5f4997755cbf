"""Vertex subsampling on the stand-in body: deterministic, unique, even over the surface, denser on the feet."""

from __future__ import annotations

import numpy as np
import pytest

from fusion_model.subsample import FOOT_JOINTS, coverage_radius, farthest_point_sampling, surface_subsample


@pytest.fixture(scope="module")
def body() -> dict[str, np.ndarray]:
    from fusion_model.standin import standin_arrays

    a = standin_arrays()
    return {"v": np.asarray(a["v_template"]), "f": np.asarray(a["f"]), "w": np.asarray(a["weights"])}


@pytest.fixture(scope="module")
def chosen(body: dict) -> np.ndarray:
    return surface_subsample(body["v"], body["f"], body["w"], n=1500, foot_fraction=0.15, seed=0)


def test_deterministic_unique_indices(body: dict, chosen: np.ndarray) -> None:
    assert chosen.dtype == np.int64 and chosen.shape == (1500,)
    assert len(np.unique(chosen)) == 1500 and chosen.min() >= 0 and chosen.max() < len(body["v"])
    np.testing.assert_array_equal(chosen, surface_subsample(body["v"], body["f"], body["w"], n=1500, seed=0))
    other = surface_subsample(body["v"], body["f"], body["w"], n=1500, seed=1)
    assert not np.array_equal(other, chosen) and len(np.unique(other)) == 1500


def test_denser_on_the_feet(body: dict, chosen: np.ndarray) -> None:
    is_foot = body["w"][:, list(FOOT_JOINTS)].sum(1) >= 0.5
    assert 0 < is_foot.mean() < 0.15
    # samples per unit of surface: foot vertices must be sampled several times more often per area
    even = surface_subsample(body["v"], body["f"], body["w"], n=1500, foot_fraction=0.0)
    on_feet, on_feet_even = is_foot[chosen].mean(), is_foot[even].mean()
    assert on_feet >= 0.15 and on_feet > 1.8 * on_feet_even
    assert coverage_radius(body["v"], chosen, np.flatnonzero(is_foot)) < 0.8 * coverage_radius(
        body["v"], even, np.flatnonzero(is_foot))


def test_covers_the_whole_surface(body: dict, chosen: np.ndarray) -> None:
    v, f = body["v"], body["f"]
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    spacing = np.sqrt(area / 1500)  # mean spacing of 1500 evenly spread samples
    radius = coverage_radius(v, chosen)
    assert radius < 1.5 * spacing
    random = np.random.default_rng(0).choice(len(v), 1500, replace=False)
    assert radius < 0.6 * coverage_radius(v, random)


def test_skips_unused_vertices_and_checks_input(body: dict) -> None:
    v, f = body["v"], body["f"]
    extra = np.vstack([v, [[5.0, 5.0, 5.0]]])  # far away: the first pick of plain FPS, but in no face
    idx = surface_subsample(extra, f, None, n=200)
    assert len(v) not in idx
    with pytest.raises(ValueError, match="surface vertices"):
        surface_subsample(v, f, None, n=len(v) + 1)
    with pytest.raises(ValueError, match="out of range"):
        surface_subsample(v, f + len(v), None, n=10)
    with pytest.raises(ValueError, match=r"weights: expected shape"):
        surface_subsample(v, f, body["w"][:10], n=10)


def test_farthest_point_sampling_closed_form() -> None:
    pts = np.array([[0.0, 0, 0], [1, 0, 0], [10, 0, 0], [5, 0, 0], [2, 0, 0]])
    np.testing.assert_array_equal(farthest_point_sampling(pts, 3, start=0), [0, 2, 3])
