"""The performance table of the README from `meps-dist bench`'s JSON files.

.venv/bin/python experiments/engineering/bench_table.py    # reads experiments/results/bench/*.json, writes its table.md
.venv/bin/python experiments/engineering/bench_table.py experiments/results/bench/issue16   # another folder's
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parents[1] / "results" / "bench"


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    here = Path(args[0]) if args else HERE
    results = {}
    for path in sorted(here.glob("*.json")):
        result = json.loads(path.read_text())
        if "rows" in result and "command" in result:  # (not scale.json: bench_scale.py's)
            results[path] = result
    # bench files from 2026-12-20 on probe the ceiling around every stretch: their probes' range
    # and the equal-split idle they imply get columns of their own
    probed = any("ceiling_probes" in r for result in results.values() for r in result["rows"])
    lines = [
        "| task | run | workers | ceiling steps/s | trainer steps/s | ratio | speedup (2 vs 1) | idle | learner | "
        "physics share |" + (" ceiling probes | equal-split idle |" if probed else ""),
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|" + ("---:|---:|" if probed else ""),
    ]
    sources = []
    for path, result in results.items():
        sources.append(
            f"- `{path.name}`: `{result['command']}` ({result['date']}, {result['machine']['cpus']} CPUs, "
            f"worker niceness {result['rows'][0]['worker_niceness'][0]})"
        )
        for r in result["rows"]:
            run = r["algo"] + ("" if not r["overrides"] else " " + " ".join(r["overrides"]))
            run += f" (from {Path(r['start']).name})" if r.get("start") else ""
            speedup = f"{r['speedup']:.2f}" if r["speedup"] is not None and r["workers"] > 1 else "-"
            line = (
                f"| {r['task']} | {run} | {r['workers']} | {r['ceiling_steps_per_s']:,.0f} | "
                f"{r['trainer_steps_per_s']:,.0f} | "
                f"{r['ratio']:.2f} | {speedup} | {r['idle_fraction']:.1%} | {r['learner_share']:.1%} | "
                f"{r['physics_share']:.2f} |"
            )
            if probed:
                probes = r.get("ceiling_probes") or []
                even = r.get("idle_equal_split")
                line += (f" {min(probes):,.0f}-{max(probes):,.0f} |" if probes else " - |") + (
                    f" {even:.1%} |" if even is not None else " - |"
                )
            lines.append(line)
    text = "\n".join(lines) + "\n\nFrom:\n\n" + "\n".join(sources) + "\n"
    (here / "table.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
