"""The main job until the scheduler exists: a scripted bimanual pick-and-place, rendered."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from tandem.config import EnvConfig, SceneConfig
from tandem.envs.batched import BimanualEnv
from tandem.envs.layout import sample_layout
from tandem.envs.scripted import pick_place_targets
from tandem.sim.render import SimRenderer, write_video


@dataclass
class DemoArgs:
    """Render a scripted squeeze-lift-carry-place of one box into the bin to an MP4."""

    out: str = "runs/demo/rollout.mp4"
    """Where the video goes."""
    seconds: float = 8.5
    seed: int = 0
    camera: str = "front"
    """MJCF camera name: front or top."""
    width: int = 640
    height: int = 480


def run_demo(args: DemoArgs) -> Path:
    cfg = EnvConfig(num_envs=1, scene=SceneConfig(n_boxes=1))
    env = BimanualEnv(cfg, seed=args.seed)
    layout = sample_layout(np.random.default_rng(args.seed), cfg.scene, regions=("shared",))
    layout.yaw[:] = 0.0
    env.reset(layouts=[layout])
    renderer = SimRenderer(env.backend, 0, camera=args.camera, height=args.height, width=args.width)
    box_xy, size = layout.pos[None, 0, :2], layout.size[None, 0]
    frames = [renderer.frame()]
    for i in tqdm(range(int(args.seconds * cfg.policy_hz)), desc="demo", unit="step"):
        env.set_targets(*pick_place_targets(i * env.dt, box_xy, size, cfg.scene.bin_center))
        env.step()
        frames.append(renderer.frame())
    renderer.close()
    path = write_video(args.out, frames, fps=cfg.policy_hz)
    box = env.observe()["box_pos"][0, 0]
    print(f"box ended at x={box[0]:.3f} y={box[1]:.3f} z={box[2]:.3f} m; bin centre {cfg.scene.bin_center}")
    return path
