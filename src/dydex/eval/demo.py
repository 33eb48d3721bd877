"""`dydex demo`: a few dozen handovers with the committed RGB policy, on training and unseen objects.

    dydex demo                      # 2 episodes of each of the 18 objects, ~30 s on 2 cores
    dydex demo --episodes 5 --objects train

Prints the per-object hit and success table, and writes to `--out`: the table (eval.md, eval.csv,
eval.json), MP4s of the first episode of one training and one unseen object (external camera |
head camera), and `strip.png`, a two-view frame strip of the first of them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import imageio.v2 as imageio

from dydex.eval.evaluate import EvalConfig, evaluate
from dydex.eval.report import markdown
from dydex.eval.video import strip


@dataclass
class DemoConfig:
    """Run a few dozen handovers with the committed RGB policy pair; table, videos, frame strip."""

    checkpoint: Path = Path("checkpoints/mappo_rgb")
    """Run directory of the policy pair (default: the committed RGB policy)."""
    objects: str = "all"
    """"train", "unseen", "all", catalogue names or a user object file."""
    episodes: int = 2
    """Episodes per object."""
    seed: int = 0
    """Seed of the env."""
    randomization: bool = True
    """Domain randomisation on."""
    out: Path = Path("out/demo")
    """Output directory."""

    def __post_init__(self) -> None:
        if self.seed < 0:
            raise ValueError(f"DemoConfig.seed must be >= 0, got {self.seed}")
        if self.episodes < 1:
            raise ValueError(f"DemoConfig.episodes must be >= 1, got {self.episodes}")


def demo(cfg: DemoConfig) -> str:
    """Run the demo; return the table and the paths written."""
    result = evaluate(
        EvalConfig(
            checkpoint=cfg.checkpoint,
            objects=cfg.objects,
            episodes=cfg.episodes,
            envs_per_object=cfg.episodes,
            seed=cfg.seed,
            randomization=cfg.randomization,
            human_policy=None,
            out=cfg.out,
            video=True,
            video_envs=2,
        )
    )
    first = next(iter(result["frames"].values()))
    path = Path(cfg.out) / "strip.png"
    imageio.imwrite(path, strip(first, count=6))
    a = result["table"]["average"]
    lines = [
        markdown(result),
        "",
        f"{a['episodes']} handovers ({result['feature_source']} features): hit {100 * a['hit_rate']:.1f}%, "
        f"success {100 * a['success_rate']:.1f}%",
        f"written: {cfg.out}/eval.md, eval.csv, eval.json, strip.png",
        "videos: " + ", ".join(result["videos"]),
    ]
    return "\n".join(lines)
