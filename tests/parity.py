"""Comparing our models' outputs with a stored upstream parity fixture."""

from __future__ import annotations

from collections.abc import Mapping

from torch import Tensor


def assert_matches_fixture(ours: Mapping[str, Tensor], reference: Mapping[str, Tensor], atol: Mapping[str, float]):
    """Every fixture tensor is reproduced in shape and within its absolute tolerance."""
    assert set(ours) == set(reference) == set(atol)
    for name, tol in atol.items():
        assert ours[name].shape == reference[name].shape, name
        err = (ours[name] - reference[name]).abs().max().item()
        assert err <= tol, f"{name}: max abs error {err:.2e} > {tol:.0e}"
