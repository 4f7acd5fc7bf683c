"""The README's modem table: a mission flown on each modem preset with each leader prediction.

``python -m swarm.bench.link_table [mission] [--out DIR] [--presets a,b] [--predictions a,b]
[--set KEY=VALUE]``
simulates every (preset, prediction) pair and prints one Markdown row per pair: the followers'
steady RMS tracking error, the connectivity, the age of information at the followers (mean and
max age of the leader state acted on), the collisions, and the message sizes on the air.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from swarm.mission import load_mission
from swarm.runtime.commands import finish_results
from swarm.sim.simulate import simulate

PRESETS = ("micromodem_psk", "micromodem_fsk", "m64")
PREDICTIONS = ("hold", "extrapolate", "plan")


def row(preset: str, prediction: str, summary: dict) -> str:
    """One Markdown row from a run's summary.json content."""
    followers = [a for a, s in summary["agents"].items() if s["role"] == "follower"]
    rms = max(summary["agents"][a]["steady_rms_tracking_error_m"] or float("nan") for a in followers)
    ages = [summary["agents"][a].get("leader_age_of_information_s", {}) for a in followers]
    mean_age = max(a.get("mean_s") or float("nan") for a in ages)
    max_age = max(a.get("max_s") or float("nan") for a in ages)
    links = summary["links"].values()
    collisions = sum(link["dropped_collision"] for link in links)
    half_duplex = sum(link["dropped_half_duplex"] for link in links)
    sizes = [link["mean_payload_bytes"] for link in links if link["delivered"]]
    size = f"{min(sizes):.0f}-{max(sizes):.0f}" if sizes else "-"
    return (
        f"| {preset} | {prediction} | {rms:.2f} | {summary['team']['connectivity_fraction']:.2f} | "
        f"{mean_age:.1f} / {max_age:.1f} | {collisions} / {half_duplex} | {size} |"
    )


HEADER = (
    "| preset | prediction | follower steady RMS [m] (worst) | connectivity | leader AoI mean / max [s] "
    "| collisions / half-duplex losses | mean message [B] |\n|---|---|---|---|---|---|---|"
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("mission", nargs="?", default="mission_files/paper.yaml")
    parser.add_argument("--out", default="runs/link_table")
    parser.add_argument("--presets", default=",".join(PRESETS))
    parser.add_argument("--predictions", default=",".join(PREDICTIONS))
    parser.add_argument("--set", action="append", default=[], help="KEY=VALUE, as swarm simulate --set")
    args = parser.parse_args()
    lines = [HEADER]
    for preset in args.presets.split(","):
        for prediction in args.predictions.split(","):
            mission = load_mission(
                Path(args.mission),
                [f"link.preset={preset}", f"controller.leader_prediction={prediction}", *args.set],
            )
            out = Path(args.out) / f"{preset}-{prediction}"
            result = simulate(mission, out)
            stats = {"wall_s": result.wall_s, "links": result.links, "codec": result.codec}
            finish_results(out, stats, plots=False)
            summary = json.loads((out / "summary.json").read_text())
            lines.append(row(preset, prediction, summary))
            print(lines[-1], flush=True)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
