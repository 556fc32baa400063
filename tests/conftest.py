"""Shared fixtures: fixed seeds, one torch thread, the test data, the virtual rig (`serve`)."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
TEST_DATA = Path(__file__).resolve().parent / "data"
HAPCTL = Path(sys.executable).parent / "hapctl"


@pytest.fixture
def rng() -> np.random.Generator:
    """A numpy generator with a fixed seed; tests that need randomness take this."""
    return np.random.default_rng(20261212)


@pytest.fixture(autouse=True)
def _seed_everything():
    """Fix the global seeds too, for code under test that uses them."""
    np.random.seed(1234)  # noqa: NPY002 - legacy global state some libraries read
    try:
        import torch
    except ImportError:  # pragma: no cover
        yield
        return
    torch.manual_seed(1234)
    torch.set_num_threads(1)
    yield


@pytest.fixture
def shared_dir() -> Path:
    """../shared beside the project, for the one test that runs its yardstick program (which the
    project does not copy); skip when absent. Everything else the tests need is in tests/data."""
    if not SHARED.is_dir():
        pytest.skip("../shared is not present")
    return SHARED


@pytest.fixture
def test_data() -> Path:
    """tests/data: the benchmark targets and the electrode table, shipped with the project."""
    return TEST_DATA


@pytest.fixture(scope="module")
def serve_args() -> tuple[str, ...]:
    """The options of the module's `hapctl sim serve`; a module overrides this fixture."""
    return ("--scene", "leaf", "--seed", "5", "--no-homing-lock")


@pytest.fixture(scope="module")
def serve(serve_args: tuple[str, ...], tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict]:
    """`hapctl sim serve` as a user runs it, a subprocess for the module's tests: the endpoints
    it prints (gantry and biotac ptys, camera and control `tcp://` addresses). Fails when it
    prints nothing within 90 s or does not exit 0 on SIGINT (its stderr in the message)."""
    err_path = tmp_path_factory.mktemp("serve") / "stderr.txt"
    with open(err_path, "wb") as err:  # a file, not a pipe nobody reads: its logging never blocks it
        proc = subprocess.Popen([str(HAPCTL), "sim", "serve", *serve_args], stdout=subprocess.PIPE,
                                stderr=err, cwd=ROOT,
                                env={**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"})

    def stderr_tail() -> str:
        return err_path.read_text(errors="replace")[-2000:]

    try:
        assert proc.stdout is not None
        line, deadline = b"", time.monotonic() + 90.0
        while not line.endswith(b"\n") and time.monotonic() < deadline:
            if select.select([proc.stdout], [], [], 0.1)[0]:
                ch = os.read(proc.stdout.fileno(), 1)
                if not ch:
                    break
                line += ch
        if not line.endswith(b"\n"):
            pytest.fail(f"hapctl sim serve {' '.join(serve_args)} printed no endpoints: {stderr_tail()}")
        ends = json.loads(line)
        assert {"gantry", "biotac", "camera", "control"} <= set(ends), ends
        yield ends
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            code = proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            code = proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()
    assert code == 0, f"hapctl sim serve exited {code}: {stderr_tail()}"
