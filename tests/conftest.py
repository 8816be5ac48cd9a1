"""Shared fixtures: where the real recordings are, and skipping cleanly when they are absent."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"real recordings not found at {path} (they live beside the repository, in ../shared/data)")
    return path


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data`` (skips the test when it is absent, e.g. on a user's machine)."""
    return _need(SHARED_DATA)


@pytest.fixture(scope="session")
def drives_dir(shared_data: Path) -> Path:
    return _need(shared_data / "drives")


@pytest.fixture(scope="session")
def ubx_dir(shared_data: Path) -> Path:
    return _need(shared_data / "ubx")


@pytest.fixture(scope="session")
def drive_paths(drives_dir: Path) -> list[Path]:
    from odonetd.data.drive import find_drives

    paths = find_drives(drives_dir)
    if not paths:
        pytest.skip(f"no drive folders in {drives_dir}")
    return paths
