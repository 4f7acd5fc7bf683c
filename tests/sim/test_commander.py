"""The coordinator's commands (swarm.sim.commander): rolling windows of the mission's schedules
that stop when the coordinator drops, and what AUV1 holds past the last window's end."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.mission import Mission, load_mission, reference_at
from swarm.sim.commander import Commander, command_for
from tests.support.repo import PAPER


def test_commands_cover_a_window_and_stop_when_the_coordinator_drops() -> None:
    mission = load_mission(PAPER, faults=["drop-coordinator@50"])
    commander = Commander(mission)
    sent = {k: commander.command(k, k * 0.1) for k in range(0, 600)}
    times = sorted(k * 0.1 for k, c in sent.items() if c is not None)
    assert times[0] == 0.0 and times[-1] == pytest.approx(49.0)
    assert np.allclose(np.diff(times), mission.network.command_period_s)
    last = sent[490]
    assert max(s.end_s for s in last.reference) == pytest.approx(59.0)
    # What AUV1 knows past the window's end: the pose at its end, held (no rate).
    pose_end, rate_end, _ = reference_at(list(last.reference), 59.0)
    pose_late, rate_late, _ = reference_at(list(last.reference), 80.0)
    np.testing.assert_allclose(pose_late, pose_end)
    assert not rate_late.any() and rate_end.any()
    np.testing.assert_allclose(pose_end, mission.reference_at(59.0)[0])
    # Within the window the command agrees with the mission.
    for t in (49.0, 52.5, 58.9):
        np.testing.assert_allclose(reference_at(list(last.reference), t)[0], mission.reference_at(t)[0])


def test_whole_schedule_command_is_the_mission(paper_mission: Mission) -> None:
    mission = paper_mission
    command = command_for(mission, 0, 0.0)
    assert list(command.reference) == mission.reference and list(command.formation) == mission.formation


@pytest.mark.parametrize(("preset", "formation_end"), [("propagation", 10.0), ("m64", 41.0)])
def test_formation_segments_cover_the_relays_lead_where_it_relays_ahead(
    preset: str, formation_end: float
) -> None:
    # The head relays a segment only as early as it knows it: under the modem presets (formation
    # relayed 40 s ahead) the formation window is the lead and a command period; the reference's
    # stays network.command_horizon_s (what AUV1 flies on if the coordinator is lost).
    mission = load_mission(PAPER, [f"link.preset={preset}"])
    command = command_for(mission, 0, 0.0, horizon_s=mission.network.command_horizon_s)
    assert max(s.end_s for s in command.reference) == pytest.approx(10.0)
    assert max(s.end_s for s in command.formation) == pytest.approx(formation_end)
