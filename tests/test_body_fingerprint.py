"""The body fingerprint tells bodies apart but ignores last-bit differences between machines."""

from __future__ import annotations

import dataclasses

import numpy as np

from fusion_model.body import load_body_arrays
from fusion_model.body.fingerprint import body_fingerprint
from fusion_model.checkpoint import load_fusion_model


def test_last_bit_noise_keeps_the_fingerprint_and_real_changes_do_not() -> None:
    arrays = load_body_arrays("standin")
    base = body_fingerprint(arrays)
    rng = np.random.default_rng(0)
    # What a CPU with another exp/sum kernel produces: relative differences of ~1e-15.
    noisy = dataclasses.replace(arrays, weights=arrays.weights * (1 + 1e-15 * rng.standard_normal(arrays.weights.shape)),
                                v_template=np.nextafter(arrays.v_template, np.inf))
    assert body_fingerprint(noisy) == base
    moved = arrays.v_template.copy()
    moved[0, 1] += 1e-5  # 10 micrometres on one vertex is another body
    assert body_fingerprint(dataclasses.replace(arrays, v_template=moved)) != base
    assert body_fingerprint(dataclasses.replace(arrays, shapedirs=arrays.shapedirs[..., :9])) != base


def test_shipped_weights_match_the_stand_in_built_here() -> None:
    model = load_fusion_model("default")  # refuses a body whose fingerprint differs
    assert model.body.fingerprint == body_fingerprint(load_body_arrays("standin"))
