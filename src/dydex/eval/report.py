"""The evaluation's files: the paper's table in Markdown, one CSV row per object, and their readers.

`markdown`, `to_csv` write what `dydex eval` (`eval.evaluate.evaluate`) measured; `read_csv`,
`read_markdown` parse them back (tests, report tables in the docs).
"""

from __future__ import annotations

import csv
import io

import numpy as np

from dydex.envs.handover import FAILURES

HUMAN_KEYS = ("jerk_rms", "apex", "curvature", "kl_human")
"""Human-likeness figures, in table order (see `dydex.eval.metrics`)."""
HUMAN_LABELS = {
    "jerk_rms": "arm jerk RMS (rad/s^3)",
    "apex": "arc apex above release (m)",
    "curvature": "arc curvature (1/m)",
    "kl_human": "KL(pi* || thrower) per step (nats)",
}


def markdown(result: dict) -> str:
    """The paper's table (one column per object and their average, rows hit and success rate), the
    failure counts (one column per object and their total) and, where measured, the human-likeness
    figures; with the scripted baseline, its per-object rates and failure counts beside."""
    table = result["table"]
    names = [k for k in table if k != "average"]
    scripted = result.get("scripted")

    def head(last: str) -> list[str]:
        return ["| | " + " | ".join([*names, last]) + " |", "|---" * (len(names) + 2) + "|"]

    def rates(source: dict, suffix: str = "") -> list[str]:
        return [
            f"| {label}{suffix} | "
            + " | ".join(f"{100 * source[n][metric]:.1f}%" for n in [*names, "average"])
            + " |"
            for metric, label in (("hit_rate", "Hit rate"), ("success_rate", "Success rate"))
        ]

    def failures(source: dict, suffix: str = "") -> list[str]:
        cols = [*names, "average"]  # "average" holds the totals (see `metrics.summarise`)
        return [
            f"| {f}{suffix} | " + " | ".join(str(source[n]["failures"][f]) for n in cols) + " |"
            for f in FAILURES
        ]

    lines = head("avg.") + rates(table)
    lines += ["", "Episodes ending on each failure (one episode can meet several):", "", *head("total")]
    lines += failures(table)
    if scripted is not None:
        lines += failures(scripted, ", scripted")
    if "human" in table["average"]:
        lines += ["", "Human-likeness of the throws (means per object):", "", *head("avg.")]
        own = "experts" if result.get("checkpoint") == "experts" else "policy"
        for source, label in (("table", own), ("scripted", "scripted")):
            if source not in result:
                continue
            for k in HUMAN_KEYS:
                if k in result[source]["average"].get("human", {}):
                    cells = [
                        _fmt(result[source][n].get("human", {}).get(k, float("nan")))
                        for n in [*names, "average"]
                    ]
                    lines.append(f"| {HUMAN_LABELS[k]}, {label} | " + " | ".join(cells) + " |")
    if scripted is not None:
        s = scripted["average"]
        lines += [
            "",
            "Scripted thrower (catcher holding still), same objects and seeds: "
            f"hit {100 * s['hit_rate']:.1f}%, success {100 * s['success_rate']:.1f}% on average.",
            "",
            *head("avg."),
            *rates(scripted, ", scripted"),
        ]
    return "\n".join(lines)


def _fmt(x: float) -> str:
    if not np.isfinite(x):
        return "–"
    return f"{x:.3g}"


def to_csv(result: dict) -> str:
    """One row per object, then "average" (the mean over the objects of every column: episodes,
    rates, failure counts, human-likeness) and "total" (episodes and failure counts summed over
    the objects; the rate and human-likeness cells empty)."""
    table = result["table"]
    names = [k for k in table if k != "average"]
    human = list(HUMAN_KEYS)
    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(["object", "episodes", "hit_rate", "success_rate", *FAILURES, *human])
    for name in names:
        row, h = table[name], table[name].get("human", {})
        writer.writerow(
            [name, row["episodes"], f"{row['hit_rate']:.6f}", f"{row['success_rate']:.6f}"]
            + [row["failures"][f] for f in FAILURES]
            + [f"{h[k]:.6g}" if k in h else "" for k in human]
        )
    avg, h = table["average"], table["average"].get("human", {})
    mean = lambda values: f"{np.mean(values):.6g}"  # noqa: E731
    writer.writerow(
        ["average", mean([table[n]["episodes"] for n in names])]
        + [f"{avg['hit_rate']:.6f}", f"{avg['success_rate']:.6f}"]
        + [mean([table[n]["failures"][f] for n in names]) for f in FAILURES]
        + [f"{h[k]:.6g}" if k in h else "" for k in human]
    )
    writer.writerow(
        ["total", sum(table[n]["episodes"] for n in names), "", ""]
        + [sum(table[n]["failures"][f] for n in names) for f in FAILURES]
        + [""] * len(human)
    )
    return buf.getvalue()


def read_csv(text: str) -> dict[str, dict[str, float]]:
    """Parse `to_csv` output back: object -> column -> number (NaN for empty cells)."""
    rows = csv.DictReader(io.StringIO(text))
    return {
        r["object"]: {k: float(v) if v != "" else float("nan") for k, v in r.items() if k != "object"}
        for r in rows
    }


def read_markdown(text: str) -> dict[str, dict[str, float]]:
    """Parse the hit and success rows of `markdown` output: object -> metric -> rate in [0, 1]."""
    lines = [ln for ln in text.splitlines() if ln.startswith("|")]
    names = [c.strip() for c in lines[0].strip("|").split("|")][1:]
    out: dict[str, dict[str, float]] = {("average" if n == "avg." else n): {} for n in names}
    for ln in lines[2:4]:
        cells = [c.strip() for c in ln.strip("|").split("|")]
        metric = {"Hit rate": "hit_rate", "Success rate": "success_rate"}[cells[0]]
        for n, c in zip(out, cells[1:], strict=True):
            out[n][metric] = float(c.rstrip("%")) / 100
    return out
