"""``swarm campaign --ray``: a small campaign as Ray tasks on a real local Ray cluster (two CPUs,
no dashboard), shut down after; and without Ray, a message that names the extra to install."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from typer.testing import CliRunner

from swarm.campaign.generate import write_missions
from swarm.campaign.runner import RayUnavailable, run_campaign
from swarm.campaign.spec import load_spec
from swarm.cli import app
from tests.support.repo import REPO_ROOT

SPEC_FILE = REPO_ROOT / "mission_files" / "campaign" / "spec.yaml"


@pytest.fixture
def local_ray() -> Iterator[object]:
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        yield ray
    finally:
        ray.shutdown()


def test_a_small_campaign_on_a_local_ray_cluster(tmp_path: Path, local_ray) -> None:
    written = write_missions(load_spec(SPEC_FILE), [1, 2], tmp_path / "missions", str(SPEC_FILE))
    out = tmp_path / "campaign"
    done = []
    result = run_campaign(
        [path for _, path in written],
        out,
        jobs=2,
        overrides=["duration_s=3"],
        ray_address="auto",
        progress=lambda row, n, total: done.append((row["mission"], n, total)),
    )
    assert local_ray.is_initialized(), "a Ray this process started is left to it"
    assert sorted(name for name, _, _ in done) == ["gen-0001", "gen-0002"]
    assert [n for _, n, _ in done] == [1, 2]
    for row in result.rows:
        assert row["error"] == "", row["error"]
        assert row["team.steps"] == 30 and row["pass"] in ("pass", "fail")
        assert Path(row["run_dir"], "summary.json").exists()
    assert (out / "table.csv").read_text().count("\n") == 3


def test_ray_missing_is_named_with_its_extra(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    with pytest.raises(RayUnavailable, match=r"dnmpc-swarm\[ray\]"):
        run_campaign([SPEC_FILE], tmp_path, ray_address="local")
    result = CliRunner().invoke(
        app, ["campaign", str(SPEC_FILE), "--seeds", "0:1", "--ray", "local", "--out", str(tmp_path / "c")]
    )
    assert result.exit_code == 2 and "dnmpc-swarm[ray]" in " ".join(result.output.split())
