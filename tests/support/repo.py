"""Where the repository's files are, from any test folder, and how to run the CLI in a fresh
interpreter."""

from __future__ import annotations

import sys
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
"""The repository's top folder (``tests/support/repo.py`` is two folders below it)."""
MISSION_FILES = REPO_ROOT / "mission_files"
PAPER = MISSION_FILES / "paper.yaml"
PAPER_CURRENT = MISSION_FILES / "paper_current.yaml"
SWARM_CLI = [sys.executable, "-m", "swarm.cli"]
"""``swarm`` as a subprocess of the interpreter that runs the tests."""
