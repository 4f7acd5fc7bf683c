"""``swarm run`` in lockstep reproduces ``swarm simulate`` step for step on every modem preset.

The modem presets send the acoustic codec's frames over TDMA on a shared, half-duplex medium:
the emulator encodes each sender's broadcast (its codec holds what each sender has sent), each
agent process decodes its own deliveries (its codec holds what each sender's entries were), and
the agents decide from the same MAC schedule when to transmit; agents and codecs take the same
surface briefing from the mission file, and the head relays the formation schedule ahead. The
run must be the simulation's, state for state and frame for frame, counters of the shared medium
and of the codec included.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from swarm.mission import load_mission
from tests.support.missions import MissionFile, paper_data
from tests.support.runs import STATE_COLUMNS, simulate_and_run

COUNTERS = (
    "sent",
    "delivered",
    "dropped_range",
    "dropped_collision",
    "dropped_half_duplex",
    "frames_sent",
    "frames_delivered",
    "bits_on_air",
)


@pytest.mark.parametrize("preset", ["micromodem_psk", "micromodem_fsk", "m64"])
def test_modem_preset_lockstep_run_reproduces_simulate(
    preset: str, tmp_path: Path, mission_file: MissionFile
) -> None:
    data = paper_data()
    # Long enough for two slots' frames to be delivered on the slowest preset, and on the M64
    # for the head's first formation entry relayed ahead (in its second slot, at 6 s, in the
    # state's place) to arrive.
    data.update(duration_s=12.0, name=f"paper_{preset}")
    data["link"] = {"preset": preset}
    data.setdefault("controller", {}).update(solver="rti", leader_prediction="plan")
    path = mission_file(data, f"paper_{preset}.yaml")
    mission = load_mission(path)
    simulated, outcome = simulate_and_run(mission, path, tmp_path, (*STATE_COLUMNS, "leader_msg_age_s"))
    links = outcome.stats["emulator/emulator"]["links"]
    assert links.keys() == simulated.links.keys()
    for name, counters in simulated.links.items():
        for counter in COUNTERS:
            assert links[name][counter] == counters[counter], (name, counter)
    delivered = sum(counters["delivered"] for counters in simulated.links.values())
    # On the slowest (80 bit/s FSK: 3.2-s frames) the first two slots' frames reach the other two.
    assert delivered >= 4
    assert all(
        c["dropped_collision"] == 0 and c["dropped_half_duplex"] == 0 for c in simulated.links.values()
    )
    codec = outcome.stats["emulator/emulator"]["codec"]
    assert codec == simulated.codec
    if preset == "m64":
        assert codec["state_replaced"] >= 1
