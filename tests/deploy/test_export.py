"""`dydex export`: onnxruntime equals torch on 1,000 recorded observations; the manifest says what
the env does; a changed file or a missing manifest is refused."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from dydex.deploy.manifest import read_manifest
from dydex.deploy.runtime import session
from dydex.envs.handover import AGENTS, HandoverEnv
from dydex.eval.evaluate import PolicyPair, load_algorithm, run_env_config

ROOT = Path(__file__).parents[2]
RGB, GEOMETRIC = ROOT / "checkpoints" / "mappo_rgb", ROOT / "checkpoints" / "mappo_cpu_geometric"

N_ENVS, N_STEPS = 20, 50  # 1,000 recorded observations per agent and 1,000 head-camera frames


def _record(checkpoint, frames: list | None = None) -> dict[str, np.ndarray]:
    """Observations of a policy pair acting in its own env on the exact features (randomisation
    on); the head-camera frame of every env at every step appended to `frames` where it is given."""
    from dydex.sim.batch_render import RenderConfig
    from dydex.vision.camera import HeadCamera

    env_cfg = run_env_config(checkpoint, num_envs=N_ENVS, objects="train", feature_source="geometric")
    env = HandoverEnv(env_cfg, seed=1)
    pair = PolicyPair(checkpoint, env)
    camera = None
    if frames is not None:
        camera = HeadCamera(env, RenderConfig(width=96, height=96, camera=env.scene.robot.camera))
    obs, record = env.reset(seed=1), {a: [] for a in AGENTS}
    for _ in range(N_STEPS):
        for a in AGENTS:
            record[a].append(obs[a].copy())
        if camera is not None:
            frames.append(camera.render(env)[0])
        obs = env.step(pair.act(env, obs)[0])[0]
    if camera is not None:
        camera.close()
    env.close()
    return {a: np.concatenate(v).astype(np.float32) for a, v in record.items()}


@pytest.fixture(scope="module")
def recorded():
    """Per checkpoint, its pair's observations (`_record`); the geometric run's head-camera frames."""
    frames = []
    obs = {"geometric": _record(GEOMETRIC, frames), "rgb": _record(RGB)}
    return obs, np.concatenate(frames)


def _run(path, x):
    sess = session(path)
    return sess.run(None, {sess.get_inputs()[0].name: x})[0]


@pytest.mark.parametrize("name, checkpoint", [("rgb", RGB), ("geometric", GEOMETRIC)])
def test_actors_match_torch_on_recorded_observations(exports, recorded, name, checkpoint):
    obs = recorded[0][name]
    manifest = read_manifest(exports[name])
    env = HandoverEnv(
        dataclasses.replace(run_env_config(checkpoint), num_envs=1, objects="cube", feature_source="none")
    )
    algorithm, _ = load_algorithm(checkpoint, env)
    env.close()
    for agent, actor in algorithm.policy().actors.items():
        assert len(obs[agent]) == N_ENVS * N_STEPS
        with torch.no_grad():
            want = actor(torch.as_tensor(obs[agent])).numpy()
        got = _run(manifest.file(manifest.data["policies"][agent]), obs[agent])
        assert np.abs(got - want).max() <= 1e-4


def test_encoder_matches_torch_on_recorded_frames(exports, recorded):
    from dydex.vision.encoder import load_encoder

    _, frames = recorded
    assert frames.shape == (N_ENVS * N_STEPS, 96, 96, 3)
    manifest = read_manifest(exports["rgb"])
    encoder, _ = load_encoder(manifest.data["encoder"]["source"])
    with torch.no_grad():
        want = torch.cat([encoder(frames[i : i + 250]) for i in range(0, len(frames), 250)]).numpy()
    got = _run(manifest.file(manifest.data["encoder"]), frames)
    assert np.abs(got - want).max() <= 1e-4


def test_manifest_holds_the_envs_layout_scaling_filter_and_camera(exports):
    manifest = read_manifest(exports["rgb"])
    run_env = run_env_config(RGB)
    env = HandoverEnv(dataclasses.replace(run_env, num_envs=1, objects="cube", feature_source="none"))
    assert manifest.dt == pytest.approx(env.step_dt)
    assert manifest.data["control"]["rate_hz"] == pytest.approx(60.0)
    assert manifest.history == run_env.history
    assert manifest.feature_mode == run_env.feature_source == "rgb"
    for k, agent in enumerate(AGENTS):
        entry, idx = manifest.agent(agent), env.indices[agent]
        assert entry["filter"] == run_env.action_filter[k]
        assert {p: tuple(s) for p, s in entry["obs"].items()} == env.layout.obs[agent].spans()
        np.testing.assert_allclose(entry["v_max"], idx.ctrl_hi[idx.arm])
        np.testing.assert_allclose(
            np.array(entry["hand_range"]).T, [idx.ctrl_lo[idx.hand], idx.ctrl_hi[idx.hand]]
        )
        assert entry["joints"] == list(env.scene.robot.agent(agent).joints)
    cam = manifest.data["camera"]
    assert (cam["width"], cam["height"]) == (96, 96)
    assert cam["fy"] == pytest.approx(48 / np.tan(np.radians(cam["fovy_deg"]) / 2))
    assert set(manifest.data["parity"]) == {"thrower", "catcher", "encoder"}
    assert max(manifest.data["parity"].values()) <= 1e-4
    env.close()
    assert read_manifest(exports["geometric"]).data["encoder"] is None


def test_a_changed_model_file_and_a_missing_manifest_are_refused(exports, tmp_path):
    import shutil

    from dydex.deploy.runtime import Runtime

    copy = tmp_path / "copy"
    shutil.copytree(exports["geometric"], copy)
    with open(copy / "thrower.onnx", "ab") as f:
        f.write(b"\0")
    with pytest.raises(ValueError, match="sha256"):
        Runtime(copy)
    data = json.loads((copy / "manifest.json").read_text())
    (copy / "manifest.json").write_text(json.dumps(data | {"format": 99}))
    with pytest.raises(ValueError, match="format"):
        read_manifest(copy)
    with pytest.raises(FileNotFoundError, match="dydex export"):
        read_manifest(tmp_path / "nothing")


def test_a_merged_actor_exports_its_block_diagonal_layers_as_blocks():
    from dydex.deploy.export import BlockLinear, grouped
    from dydex.policies.ensemble import merge_agent
    from dydex.rl.config import MAPPOConfig
    from dydex.rl.mappo import Agent, AgentSpec

    spec = AgentSpec("catcher", obs_dim=7, act_dim=3, state_dim=9)
    members = []
    for seed in range(3):
        torch.manual_seed(seed)
        agent = Agent(spec, MAPPOConfig(hidden=(8, 6)))
        for p in agent.parameters():
            p.data.normal_(0.0, 0.5)
        members.append(agent)
    merged = Agent(spec, MAPPOConfig(hidden=(24, 18)))
    merged.load_state_dict(merge_agent([m.state_dict() for m in members]))
    blocks = grouped(merged.actor, 3)
    # The inner layer 24 -> 18 becomes three 8 -> 6 blocks; the first and last stay dense.
    kinds = [type(m).__name__ for m in blocks.net if not isinstance(m, torch.nn.ELU)]
    assert kinds == ["Linear", "BlockLinear", "Linear"]
    assert blocks.net[2].blocks.shape == (3, 8, 6)
    obs = torch.randn(32, 7)
    with torch.no_grad():
        torch.testing.assert_close(blocks(obs), merged.actor(obs), atol=1e-6, rtol=1e-6)
    # A layer that is not block-diagonal, and one member, are left as they are.
    assert not any(isinstance(m, BlockLinear) for m in grouped(members[0].actor, 2).net)
    assert grouped(merged.actor, 1) is merged.actor
