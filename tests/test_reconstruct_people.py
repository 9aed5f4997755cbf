"""People counted right over long captures: fragments merged or dropped, no identity swaps (issue 17, item 2).

The issue's own case (``mvfuse synth capture -o long --frames 3000 --people 2 --layout packed --seed 4``)
gave 5 people with tracks of at least 3 frames surviving; it gives 2 now (checked by hand, 3,000 frames
take minutes here). These captures are shorter but hold the same kind of spurious tracks: a detection
that association failed to link across views starts a track of its own for a frame or a few.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from _recon_helpers import weights_for_tests
from fusion_model.body import load_body_model
from multiview.reconstruct import ReconstructConfig, reconstruct
from multiview.synth_capture import SynthCaptureConfig, synth_capture


@pytest.fixture(scope="module")
def weights(tmp_path_factory) -> str:
    return weights_for_tests(tmp_path_factory)


def _nearest_truth(res, truth) -> list[set[int]]:
    """Per result person, the set of true people nearest to its root over its measured frames."""
    k = np.rint(res.timestamps * truth.fps).astype(int)
    out = []
    for p in range(res.num_people):
        v = res.valid[p] & ~res.filled[p]
        d = np.linalg.norm(res.joints[p, v, None, 0] - truth.joints[:, k[v], 0].transpose(1, 0, 2), axis=-1)
        out.append(set(np.argmin(d, axis=1).tolist()))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("people, scenario, layout, seed, has_fragments",
                         [(3, "spread", "packed", 0, True), (2, "crossing", "per_frame", 1, False)])
def test_people_out_equal_people_in_and_keep_their_identity(tmp_path: Path, weights: str, people: int, scenario: str,
                                                             layout: str, seed: int, has_fragments: bool) -> None:
    sc = synth_capture(tmp_path / "cap", SynthCaptureConfig(people=people, frames=300, seed=seed, scenario=scenario,
                                                             layout=layout, file_format="npz"), load_body_model("standin"))
    rep = reconstruct(sc.root, tmp_path / "r.npz", model=weights, progress=False)
    res = rep.result
    assert res.num_people == people, rep.problems
    nearest = _nearest_truth(res, sc.truth)
    assert all(len(s) == 1 for s in nearest), f"an identity swapped: {nearest}"
    assert sorted(next(iter(s)) for s in nearest) == list(range(people))  # each true person once
    assert (res.valid.sum(axis=1) >= 0.95 * 300).all()
    if has_fragments:
        # Without the minimum track length the same run keeps its fragments as people.
        raw = reconstruct(sc.root, tmp_path / "raw.npz", model=weights, config=ReconstructConfig(min_track_s=0.0),
                          progress=False)
        extra = raw.result.num_people - people
        assert extra > 0
        line = next(p for p in rep.problems if "dropped as spurious" in p)
        assert line.startswith(f"{extra} track(s) shorter than 15 frame(s) (0.50 s, --min-track)"), line
