"""The local Spot for the driver tests: one emulator per test, and a driver config for it."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from locoharv.drivers.spot_emulator import SpotEmulator


@pytest.fixture()
def spot(tmp_path: Path) -> Iterator[SpotEmulator]:
    with SpotEmulator(tmp_path) as emulator:
        yield emulator
