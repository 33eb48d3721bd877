"""The Markdown of `dydex deploy sim`: per scenario, success and interventions; the parity with eval."""

from __future__ import annotations

from typing import Any

from dydex.deploy.safety import RULES


def markdown(result: dict[str, Any]) -> str:
    """Scenario table (success, hit, held steps, violations, interventions per rule) and, when
    `dydex eval` ran beside it, the nominal success and hit of both with the binomial z."""
    lines = [
        f"deploy sim of {result['export']} ({result['checkpoint']}), objects {result['objects']}, "
        f"{result['episodes_per_object']} episodes per object, seed {result['seed']}",
        "",
        "| scenario | episodes | success | hit | episodes without intervention | held steps | "
        "injected steps | commands outside limits | " + " | ".join(RULES) + " |",
        "|---" * (8 + len(RULES)) + "|",
    ]
    for name, s in result["scenarios"].items():
        avg = s["table"]["average"]
        cells = [
            name,
            str(s["episodes"]),
            f"{100 * avg['success_rate']:.1f}%",
            f"{100 * avg['hit_rate']:.1f}%",
            str(s["episodes_without_intervention"]),
            f"{s['held_steps']} / {s['steps']}",
            str(s["injected_steps"]),
            str(s["limit_violations"]),
            *(str(s["interventions"][k]) for k in RULES),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Interventions: control steps on which each rule changed the command (summed over robots)."]
    parity = result.get("parity")
    if parity is not None:
        lines += [
            "",
            "| same seeds | success | hit |",
            "|---|---|---|",
            f"| dydex deploy sim (nominal) | {100 * parity['deploy_success']:.1f}% | "
            f"{100 * parity['deploy_hit']:.1f}% |",
            f"| dydex eval | {100 * parity['eval_success']:.1f}% | {100 * parity['eval_hit']:.1f}% |",
            f"| two-proportion z | {parity['z_success']:.2f} | {parity['z_hit']:.2f} |",
            "",
            "|z| < 1.96: equal within binomial noise (95 %).",
        ]
    return "\n".join(lines)
