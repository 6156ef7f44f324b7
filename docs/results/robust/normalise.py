"""Normalised final scores of every method of the Fig. 3 presets against the clairvoyant oracle
and against the δ-robust oracle, from the committed summaries (docs/results/<preset>.summary.json)
and the δ-robust probes (docs/results/robust/<preset>.json, written by
`paprl probe <preset> --parts robust --out docs/results/robust/<preset>`).

A method's normalised score on a seed is (method − random) / (reference − random): the method's
and the random policy's means over the final window (the summaries' 500 episodes), the reference
the clairvoyant oracle's mean over the same window, or the δ-robust oracle's over the window's
first 100 episodes (the probe's; its clairvoyant figure on those 100 is printed beside the 500's
so that the reader sees how alike the two windows are). Printed as a Markdown table: the mean
over seeds and, in brackets, the smallest and largest seed.

Run from the repository root: `python3 docs/results/robust/normalise.py`.
"""

from __future__ import annotations

import json
import statistics
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
PRESETS = ("fig3-single-rotating", "fig3-single-arc", "fig3-two-rotating", "fig3-two-arc")


def main() -> None:
    notes = []
    for i, preset in enumerate(PRESETS):
        summary = json.loads((ROOT / "docs/results" / f"{preset}.summary.json").read_text())
        probe_path = ROOT / "docs/results/robust" / preset / f"{preset}.json"
        probe = json.loads(probe_path.read_text())
        refs = summary["references"]
        robust = {seed: {round(d["delta"] * 1e3, 3): d for d in ds} for seed, ds in probe["robust"]}
        deltas = sorted(next(iter(robust.values())))
        if i == 0:
            print("| preset | method | final mean | vs clairvoyant | " + " | ".join(f"vs δ-robust {d:g} mm" for d in deltas) + " |")
            print("| --- " * (4 + len(deltas)) + "|")
        oracle_100 = statistics.fmean(robust[s][deltas[0]]["oracle_mean"] for s in robust)
        oracle_500 = statistics.fmean(refs[str(s)]["oracle_mean"] for s in robust)
        notes.append(f"{preset}: clairvoyant oracle {oracle_500:.3f} over the 500, {oracle_100:.3f} over the first 100")
        for m in summary["methods"]:
            per_seed = dict(zip(m["seeds"], m["final_mean_per_seed"], strict=True))
            cells = []
            for ref in ["clairvoyant", *deltas]:
                scores = []
                for seed, mean in per_seed.items():
                    random = refs[str(seed)]["random_mean"]
                    top = refs[str(seed)]["oracle_mean"] if ref == "clairvoyant" else robust[seed][ref]["robust_mean"]
                    scores.append((mean - random) / (top - random))
                cells.append(f"{statistics.fmean(scores):.2f} [{min(scores):.2f}, {max(scores):.2f}]")
            final = statistics.fmean(per_seed.values())
            print(f"| {preset} | {m['method']} | {final:.3f} | " + " | ".join(cells) + " |")
    print()
    for n in notes:
        print(f"- {n}")


if __name__ == "__main__":
    main()
