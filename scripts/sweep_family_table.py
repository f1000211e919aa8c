"""The families' paired results as one Markdown table, from each family's summary.json.

For each sweep directory given (default: every docs/sweeps/* whose summary.json has a paired
section), one row: complete pairs, survival with arm contacts and with the ball drive alone (each with
its exact 95 % interval), the discordant pairs each way, the exact McNemar p-value and verdict at 95 %,
and the trials per minute of its sessions. Prints the table (paste it into docs/sweeps/README.md).
Usage: python3 scripts/sweep_family_table.py [DIR ...]
"""

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
HEADER = ("| family | pairs | arm contacts survived (95 %) | ball drive only survived (95 %) | only arms | "
          "only ball drive | exact McNemar p | at 95 % | trials/min |\n|---|---|---|---|---|---|---|---|---|")


def row(name: str, summary: dict) -> str:
    """One table row of a paired summary (wallbounce.sweep.report.summarize)."""
    p = summary["paired"]
    n = p["complete_pairs"]

    def survival(count, interval):
        return f"{count}/{n} ({interval[0]:.2f}-{interval[1]:.2f})" if interval else f"{count}/{n}"

    arms = survival(p["both_survived"] + p["only_arm_contacts_survived"], p["interval_95_arm_contacts"])
    ball = survival(p["both_survived"] + p["only_ball_drive_survived"], p["interval_95_ball_drive_only"])
    verdict = f"{p['better'].replace('_', ' ')} better" if p["significant"] else "no significant difference"
    rates = [s["trials_per_minute"] for s in summary["throughput"] if s["trials_per_minute"]]
    rate = "; ".join(f"{r:.2f}" for r in rates) or "-"
    return (f"| {name} | {n} | {arms} | {ball} | {p['only_arm_contacts_survived']} | "
            f"{p['only_ball_drive_survived']} | {p['mcnemar_exact_p']:.3g} | {verdict} | {rate} |")


def main(argv):
    directories = [Path(a) for a in argv] or sorted(d for d in (ROOT / "docs" / "sweeps").iterdir() if d.is_dir())
    lines = [HEADER]
    for directory in directories:
        path = directory / "summary.json"
        summary = json.loads(path.read_text()) if path.exists() else {}
        if "paired" in summary:
            lines.append(row(directory.name, summary))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
