"""Fixtures shared by the test folders (helpers that are not fixtures are in ``tests.support``).

- ``model``: the BlueROV2 model, one per module;
- ``paper_mission``: mission_files/paper.yaml loaded, one per module (a Mission is frozen);
- ``mission_file``: writes a mission dict to a YAML file in the test's own folder;
- ``loopback_router`` / ``loopback_session``: a Zenoh router on loopback (its endpoint) and a
  client session on it, closed after the test;
- ``compile_cache``: an empty compile cache of the test's own (``SWARM_CACHE_DIR``).

The product's modules are imported inside the fixtures, so that collecting a light test file
does not import CasADi or Zenoh for fixtures it does not use.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

from tests.support.missions import MissionFile, write_mission
from tests.support.repo import PAPER

if TYPE_CHECKING:
    import zenoh

    from agents.vehicle.model import VehicleModel
    from swarm.mission import Mission


@pytest.fixture(scope="module")
def model() -> VehicleModel:
    """The BlueROV2 model with the paper's parameters, one per module."""
    from agents.vehicle.model import VehicleModel

    return VehicleModel()


@pytest.fixture(scope="module")
def paper_mission() -> Mission:
    """mission_files/paper.yaml, loaded once per module (a Mission is frozen: tests share it)."""
    from swarm.mission import load_mission

    return load_mission(PAPER)


@pytest.fixture
def mission_file(tmp_path: Path) -> MissionFile:
    """``mission_file(data, name="mission.yaml")``: ``data`` written as ``tmp_path / name``
    (keys in their order), and that path."""

    def write(data: dict[str, Any], name: str = "mission.yaml") -> Path:
        return write_mission(tmp_path / name, data)

    return write


@pytest.fixture
def loopback_router() -> Iterator[str]:
    """The endpoint of a Zenoh router of the test's own on 127.0.0.1, closed after the test."""
    from tests.support.bus import open_loopback_router

    with open_loopback_router() as endpoint:
        yield endpoint


@pytest.fixture
def loopback_session(loopback_router: str) -> Iterator[zenoh.Session]:
    """A client session on ``loopback_router``, closed after the test (before the router)."""
    from swarm.runtime.bus import client_config, open_session

    session = open_session(client_config(loopback_router))
    try:
        yield session
    finally:
        session.close()


@pytest.fixture
def compile_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An empty folder as the compile cache (``SWARM_CACHE_DIR``) of this test and the processes
    it starts."""
    from agents.compiled import codegen

    folder = tmp_path / "cache"
    monkeypatch.setenv(codegen.CACHE_ENV, str(folder))
    return folder
