"""The modem tables of the README and docs/link-model.md: a mission on each modem preset with each
leader prediction.

``python -m swarm.bench.link_table [mission] [--out DIR] [--presets a,b] [--predictions a,b]
[--set KEY=VALUE] [--from-runs]`` simulates every (preset, prediction) pair into DIR/PRESET-PREDICTION
(or, with ``--from-runs``, reads the summaries already there) and prints two Markdown tables:
one row per run (the followers' worst steady RMS tracking error, connectivity, age of information
at the followers, collisions and half-duplex losses, message sizes, the least distance between
two vehicles at the plant's steps, the worst follower's refused plans and their longest streak),
and the README's, one row
per preset with the predictions side by side.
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


def figures(summary: dict) -> dict[str, float | str]:
    """The table's figures from a run's summary.json content (worst follower where per agent)."""
    followers = [a for a, s in summary["agents"].items() if s["role"] == "follower"]

    def worst(values: list[float | None]) -> float:
        return max(float("nan") if v is None else v for v in values)

    ages = [summary["agents"][a].get("leader_age_of_information_s", {}) for a in followers]
    links = list(summary["links"].values())
    sizes = [link["mean_payload_bytes"] for link in links if link["delivered"]]
    return {
        "rms": worst([summary["agents"][a]["steady_rms_tracking_error_m"] for a in followers]),
        "connectivity": summary["team"]["connectivity_fraction"],
        "mean_age": worst([a.get("mean_s") for a in ages]),
        "max_age": worst([a.get("max_s") for a in ages]),
        "collisions": sum(link["dropped_collision"] for link in links),
        "half_duplex": sum(link["dropped_half_duplex"] for link in links),
        "bytes": f"{min(sizes):.0f}–{max(sizes):.0f}" if sizes else "–",
        "closest": summary["team"]["min_inter_agent_distance_plant_m"],
        "fallbacks": max(summary["agents"][a]["solver"]["failures"] for a in followers),
        "streak": max(summary["agents"][a]["solver"]["longest_fallback_streak_s"] for a in followers),
    }


RUN_HEADER = (
    "| preset | prediction | steady RMS (worst follower) | connectivity | leader AoI mean / max "
    "| collisions / half-duplex losses | mean message | closest vehicles | fallbacks (longest streak) |"
    "\n|---|---|---|---|---|---|---|---|---|"
)


def run_row(preset: str, prediction: str, f: dict) -> str:
    return (
        f"| `{preset}` | `{prediction}` | {f['rms']:.2f} m | {f['connectivity']:.2f} | "
        f"{f['mean_age']:.1f} / {f['max_age']:.1f} s | {f['collisions']} / {f['half_duplex']} | "
        f"{f['bytes']} B | {f['closest']:.2f} m | {f['fallbacks']} ({f['streak']:.1f} s) |"
    )


def readme_table(results: dict[tuple[str, str], dict], presets: list[str], predictions: list[str]) -> str:
    """One row per preset; per prediction "steady RMS [m] · connectivity · AoI mean/max [s]"."""
    head = " | ".join(f"`{p}`" for p in predictions)
    lines = [f"| preset | {head} | lost to the medium | bytes |", "|---|" + "---|" * (len(predictions) + 2)]
    for preset in presets:
        runs = [results[(preset, p)] for p in predictions if (preset, p) in results]
        if not runs:
            continue
        cells = []
        for p in predictions:
            r = results.get((preset, p))
            cells.append(
                "–"
                if r is None
                else f"{r['rms']:.2f} · {r['connectivity']:.2f} · {r['mean_age']:.1f}/{r['max_age']:.1f}"
            )
        collisions = sum(r["collisions"] + r["half_duplex"] for r in runs)
        low = min(int(r["bytes"].split("–")[0]) for r in runs if r["bytes"] != "–")
        high = max(int(r["bytes"].split("–")[1]) for r in runs if r["bytes"] != "–")
        lines.append(f"| `{preset}` | {' | '.join(cells)} | {collisions} | {low}–{high} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("mission", nargs="?", default="mission_files/paper.yaml")
    parser.add_argument("--out", default="runs/link_table")
    parser.add_argument("--presets", default=",".join(PRESETS))
    parser.add_argument("--predictions", default=",".join(PREDICTIONS))
    parser.add_argument("--set", action="append", default=[], help="KEY=VALUE, as swarm simulate --set")
    parser.add_argument("--from-runs", action="store_true", help="read DIR/*/summary.json, run nothing")
    args = parser.parse_args()
    presets, predictions = args.presets.split(","), args.predictions.split(",")
    results: dict[tuple[str, str], dict] = {}
    lines = [RUN_HEADER]
    for preset in presets:
        for prediction in predictions:
            out = Path(args.out) / f"{preset}-{prediction}"
            if not args.from_runs:
                mission = load_mission(
                    Path(args.mission),
                    [f"link.preset={preset}", f"controller.leader_prediction={prediction}", *args.set],
                )
                result = simulate(mission, out)
                stats = {"wall_s": result.wall_s, "links": result.links, "codec": result.codec}
                finish_results(out, stats, plots=False)
            elif not (out / "summary.json").exists():
                continue
            results[(preset, prediction)] = figures(json.loads((out / "summary.json").read_text()))
            lines.append(run_row(preset, prediction, results[(preset, prediction)]))
            print(lines[-1], flush=True)
    print("\n".join(lines))
    print()
    print(readme_table(results, presets, predictions))


if __name__ == "__main__":
    main()
