"""Offscreen rendering and video writing (headless, EGL)."""

import numpy as np
import pytest

from tandem.config import EnvConfig
from tandem.envs.batched import BimanualEnv


def test_render_frames_and_mp4(tmp_path):
    from tandem.sim.render import OFF_SAMPLES, SHADOW_SIZE, SimRenderer, write_video

    env = BimanualEnv(EnvConfig(num_envs=2), seed=0)
    env.reset()
    try:
        r = SimRenderer(env.backend, sim=1, height=96, width=128)
    except RuntimeError as e:  # no GL at all on this machine
        pytest.skip(str(e))
    # The cheap shadow map and no multisampling (4.7x faster frames), on the renderer's own model copy
    assert (r.model.vis.quality.shadowsize, r.model.vis.quality.offsamples) == (SHADOW_SIZE, OFF_SAMPLES)
    assert env.backend.get_model(1).vis.quality.shadowsize != SHADOW_SIZE
    frames = []
    for _ in range(3):
        env.step()
        frames.append(r.frame())
    r.close()
    assert frames[0].shape == (96, 128, 3) and frames[0].dtype == np.uint8
    assert frames[0].std() > 5  # a real image, not a blank buffer
    path = write_video(tmp_path / "v.mp4", frames, fps=20)
    assert path.exists() and path.stat().st_size > 1000


def test_a_frame_draws_the_boxes_at_their_layouts_size_after_a_reset():
    """A renderer made before a reset draws the sizes the reset gave the boxes, not the model's."""
    from tandem.config import SceneConfig
    from tandem.envs.layout import sample_layout
    from tandem.sim.render import SimRenderer

    env = BimanualEnv(EnvConfig(num_envs=2), seed=0)
    try:
        r = SimRenderer(env.backend, sim=1, height=24, width=32)
    except RuntimeError as e:  # no GL at all on this machine
        pytest.skip(str(e))
    lays = [sample_layout(np.random.default_rng(i), SceneConfig()) for i in range(2)]
    env.reset(layouts=lays)
    r.frame()
    box = env.idx.box_geom
    assert np.allclose(r.model.geom_size[box], lays[1].size / 2)
    assert not np.allclose(env.backend.get_model(0).geom_size[box], lays[1].size / 2)
    r.close()


def test_a_renderer_that_cannot_start_says_which_backend_to_try(monkeypatch):
    """MuJoCo reads MUJOCO_GL once, at import: a failed EGL context cannot fall back in-process,
    so the error names the backend it tried and the one to rerun with."""
    import mujoco

    from tandem.config import ConfigError
    from tandem.sim import render

    def broken(*args, **kwargs):
        raise mujoco.FatalError("gladLoadGL error")

    monkeypatch.setattr(render.mujoco, "Renderer", broken)
    monkeypatch.setenv("MUJOCO_GL", "egl")
    with pytest.raises(ConfigError, match="MUJOCO_GL=egl .*rerun with MUJOCO_GL=osmesa"):
        render._make_renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 10, 10)
