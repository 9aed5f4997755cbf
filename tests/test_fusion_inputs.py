"""Input validation shared by the fusion entry points."""

import pytest
import torch


def test_check_finite_finds_every_kind_of_non_finite_value_and_nothing_else():
    from fusion_model._checks import check_finite

    x = torch.zeros(64, 2, 300, 3)
    check_finite(x, "x")
    big = torch.full((4,), 3e38)                      # finite, but the sum overflows to inf
    check_finite(big, "big")
    for bad in (float("nan"), float("inf"), -float("inf")):
        y = x.clone()
        y[5, 1, 17, 2] = bad
        with pytest.raises(ValueError, match=r"y: 1 non-finite value\(s\), first at index \(5, 1, 17, 2\)"):
            check_finite(y, "y")
    y = x.clone()
    y[0, 0, 0, 0], y[1, 0, 0, 0] = float("inf"), -float("inf")   # inf - inf: the sum is NaN, still caught
    with pytest.raises(ValueError, match="2 non-finite"):
        check_finite(y, "y")
