"""The learnt feature grid of the condition (`ModelConfig.grid_cell_mm`): read bilinearly, local
in what it learns, off by default, and old checkpoints still load."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch

from hapctl.errors import CheckpointError, ConfigError
from hapctl.model.config import ModelConfig
from hapctl.model.cvae import CVAE
from hapctl.model.train import OnlineTrainer, load_model

GRID = ModelConfig(grid_cell_mm=5.0, grid_channels=3, first_width=40, depth=2,
                   workspace_mm=(10.0, 20.0, 60.0, 47.0))


def _bilinear(grid: np.ndarray, x: float, y: float, x0: float, y0: float, cell: float) -> np.ndarray:
    """The reference: the grid (channels, rows, cols) read at (x, y), clamped to its nodes."""
    _, rows, cols = grid.shape
    u = np.clip((x - x0) / cell, 0.0, cols - 1)
    v = np.clip((y - y0) / cell, 0.0, rows - 1)
    i, j = min(int(v), rows - 2), min(int(u), cols - 2)
    fv, fu = v - i, u - j
    return ((1 - fv) * (1 - fu) * grid[:, i, j] + (1 - fv) * fu * grid[:, i, j + 1]
            + fv * (1 - fu) * grid[:, i + 1, j] + fv * fu * grid[:, i + 1, j + 1])


def test_the_grid_covers_the_workspace_from_its_corner() -> None:
    # 50 x 27 mm at 5 mm: nodes at x = 10, 15, ..., 60 and y = 20, ..., 50 (the last past 47)
    assert GRID.grid_shape == (7, 11)
    assert GRID.cond_features == 2 * GRID.fourier_features + 3
    assert ModelConfig(grid_cell_mm=2.0).grid_shape == (74, 74)  # 145 mm: the last node at 146


def test_the_grid_is_read_bilinearly_and_clamped_at_its_edge() -> None:
    m = CVAE(GRID)
    assert m.grid is not None
    rng = np.random.default_rng(4)
    with torch.no_grad():
        m.grid.copy_(torch.from_numpy(rng.normal(size=(1, 3, 7, 11)).astype(np.float32)))
    nodes = m.grid.detach().numpy()[0]
    pts = np.concatenate([rng.uniform([0.0, 10.0], [75.0, 60.0], size=(200, 2)),  # inside and out
                          [[10.0, 20.0], [60.0, 50.0], [15.0, 25.0], [12.5, 20.0]]])
    got = m.grid_features(torch.from_numpy(pts.astype(np.float32))).detach().numpy()
    want = np.array([_bilinear(nodes, x, y, 10.0, 20.0, 5.0) for x, y in pts])
    np.testing.assert_allclose(got, want, rtol=0, atol=2e-5)
    np.testing.assert_array_equal(got[-4], nodes[:, 0, 0])  # on a node: its values
    np.testing.assert_allclose(got[-1], 0.5 * (nodes[:, 0, 0] + nodes[:, 0, 1]), atol=1e-6)


def test_a_step_moves_only_the_nodes_around_its_samples() -> None:
    torch.manual_seed(0)
    m = CVAE(GRID)
    m.train()
    x = torch.rand(64, GRID.data_dim)
    c = torch.empty(64, 2).uniform_(0.0, 1.0) * 4.0 + torch.tensor([31.0, 36.0])  # x 31-35, y 36-40
    loss, _, _ = m.loss(x, c)
    loss.backward()
    assert m.grid is not None and m.grid.grad is not None
    touched = m.grid.grad[0].abs().sum(dim=0) > 0
    rows, cols = np.nonzero(touched.numpy())
    # the samples lie between nodes x = 30, 35 (columns 4, 5) and y = 35, 40 (rows 3, 4)
    assert set(cols) == {4, 5} and set(rows) == {3, 4}


def test_a_new_grid_is_zero_and_the_default_has_none() -> None:
    m = CVAE(GRID)
    assert m.grid is not None and not m.grid.detach().any()
    default = CVAE(ModelConfig())
    assert default.grid is None
    assert not any("grid" in k for k in default.state_dict())
    assert ModelConfig().cond_features == 2 * ModelConfig().fourier_features


def test_a_checkpoint_without_the_grid_fields_loads_as_no_grid(tmp_path) -> None:
    small = ModelConfig(first_width=40, depth=2)
    path = OnlineTrainer(small, seed=0).save(tmp_path / "m.pt")
    state = torch.load(path, weights_only=True)
    for key in ("grid_cell_mm", "grid_channels"):
        del state["config"][key]  # as written before the grid existed
    torch.save(state, path)
    assert load_model(path, small).grid is None
    gridded = OnlineTrainer(GRID, seed=0).save(tmp_path / "g.pt")
    assert load_model(gridded).grid is not None
    with pytest.raises(CheckpointError, match=re.escape("grid_cell_mm: checkpoint 5.0, model 0.0")):
        load_model(gridded, GRID.replace(grid_cell_mm=0.0))


@pytest.mark.parametrize(("changes", "field"), [
    ({"grid_cell_mm": -1.0}, "grid_cell_mm"),
    ({"grid_cell_mm": float("nan")}, "grid_cell_mm"),
    ({"grid_cell_mm": 0.1}, "grid_cell_mm"),  # 1451 x 1451 nodes
    ({"grid_channels": 0}, "grid_channels"),
])
def test_bad_grid_settings_are_named(changes: dict[str, float], field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        ModelConfig(**changes)  # type: ignore[arg-type]
