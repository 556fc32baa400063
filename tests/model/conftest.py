"""Shared pieces of the model tests: small trained models are cached per session."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="session")
def feature_data():
    """20 000 uniformly placed samples of the default feature field (fixed seed)."""
    from hapctl.model.synthetic import FeatureField, uniform_positions

    field = FeatureField()
    rng = np.random.default_rng(11)
    c = uniform_positions(field.workspace_mm, 20000, rng)
    return field, field.sample(c, rng), c
