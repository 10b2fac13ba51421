"""Steps and wall time per stage of a finished uniaxial run, as a Markdown table.

    python experiments/uniaxial/stage_table.py runs/limestone

Reads ``DIR/summary.json`` (fill and confined stages, every level's stages and the
run's wall time). With levels side by side on rank groups the level rows overlap in
time, so the wall times of the rows add up to more than the run's wall time; the
last lines give both.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path


def stage_table(run_dir: str) -> str:
    s = json.loads((Path(run_dir) / "summary.json").read_text())
    lines = ["| stage | steps | wall time (s) | steps/s |", "|---|---:|---:|---:|"]
    total_steps = 0
    for st in s["fill_stages"]:
        lines.append(f"| {st['name']} | {st['steps']:,} | {st['wall_time']:.0f} | "
                     f"{st['steps'] / st['wall_time']:.0f} |".replace(",", " "))
        total_steps += st["steps"]
    for lv in s["levels"]:
        for st in lv["stages"]:
            on = f" ({lv['ranks']} rank{'s' if lv['ranks'] > 1 else ''})" if "ranks" in lv else ""
            lines.append(f"| level {lv['sigma1_target_kPa']:g} kPa{on}: {st['name']} | {st['steps']:,} | "
                         f"{st['wall_time']:.0f} | {st['steps'] / st['wall_time']:.0f} |".replace(",", " "))
            total_steps += st["steps"]
    lines.append("")
    lines.append(f"{total_steps:,} steps in all; run wall time {s['wall_time_s']:.0f} s "
                 f"({s['wall_time_s'] / 60:.1f} min) on {s['ranks']} rank(s)".replace(",", " "))
    return "\n".join(lines)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit(__doc__)
    print(stage_table(sys.argv[1]))
