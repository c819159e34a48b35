"""Shared fixtures: the `wgrl` binary (for the cross-checks against the CLI) and the GPU adapter.

Under WGRL_REQUIRE_PYTHON=1 (as .ci/run sets) neither may be missing: a skip there would hide a
broken check."""

import os
import shutil
import subprocess

import pytest

import wgrl

REQUIRED = os.environ.get("WGRL_REQUIRE_PYTHON") == "1"


def missing(what: str):
    if REQUIRED:
        pytest.fail(f"WGRL_REQUIRE_PYTHON=1 but {what}")
    pytest.skip(what)


@pytest.fixture(scope="session")
def wgrl_bin() -> str:
    path = os.environ.get("WGRL_BIN") or shutil.which("wgrl")
    if not path or not os.path.exists(path):
        missing("no wgrl binary (set WGRL_BIN)")
    return path


@pytest.fixture(scope="session")
def gpu() -> str:
    """The backend name of a wgpu adapter (lavapipe will do), for the GPU checks."""
    try:
        wgrl.make_vec("pendulum", 1, backend="gpu")
    except RuntimeError as e:
        missing(f"no wgpu adapter: {e}")
    return "gpu"


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(args, check=True, capture_output=True, text=True)
