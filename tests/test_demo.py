"""`tandem demo`: the filmed methods side by side, each filmed to its episode's end, and its charts."""

import json

import numpy as np
import pytest
from PIL import Image

from tandem.config import ConfigError
from tandem.demo import DemoArgs, Film, run_demo, side_by_side
from tandem.viz.gantt import plot_schedules


class _Renderer:
    """Stands in for SimRenderer: frame i is filled with the value i."""

    def __init__(self):
        self.calls = 0

    def frame(self):
        self.calls += 1
        return np.full((4, 6, 3), self.calls - 1, dtype=np.uint8)


class _Ex:
    def __init__(self):
        self.done = np.zeros(3, dtype=bool)


def test_film_records_env_0_up_to_the_step_its_episode_ends():
    film, ex = Film(_Renderer()), _Ex()
    film.begin(ex)  # after the reset: the first frame
    film(ex)
    ex.done[1] = True  # another env's end changes nothing
    film(ex)
    ex.done[0] = True  # env 0 ends at this step: its last frame
    film(ex)
    film(ex)
    film(ex)
    assert [int(f[0, 0, 0]) for f in film.frames] == [0, 1, 2, 3]
    assert film.renderer.calls == 4  # nothing rendered once env 0 is done
    film.begin(ex)  # the reset of another run starts a new film
    assert len(film.frames) == 1 and film.filming


class _Result:
    def __init__(self, success, ed, fault=False):
        self.success, self.ed, self.fault = success, ed, fault


def test_side_by_side_labels_each_film_and_holds_the_shorter_one_on_its_last_frame():
    h, w = 60, 80
    short = [np.full((h, w, 3), 10 * i, dtype=np.uint8) for i in range(3)]
    long = [np.full((h, w, 3), 100 + i, dtype=np.uint8) for i in range(5)]
    out = side_by_side([("ours", short, _Result(True, 0.5)), ("sequential", long, _Result(False, 0.4))], fps=10)
    assert len(out) == 5 and out[0].shape == (h, 2 * w, 3)
    body = slice(h // 2, h)  # below the label
    for i, frame in enumerate(out):
        assert (frame[body, :w] == short[min(i, 2)][body]).all()
        assert (frame[body, w:] == long[i][body]).all()
    assert (out[0][: h // 2, :w] != short[0][: h // 2]).any()  # a label was drawn on each tile
    assert (out[0][: h // 2, w:] != long[0][: h // 2]).any()
    # The end of each film says so: a label differs from the running clock's
    assert (out[1][: h // 2, :w] != out[2][: h // 2, :w]).any()
    # and it reads the episode's ED (0.5 s), not the film's length (0.2 s at 10 frames/s)
    at_len = side_by_side([("ours", short, _Result(True, 0.2))], fps=10)[-1]
    assert (at_len[: h // 2] != out[-1][: h // 2, :w]).any()


def test_side_by_side_says_done_or_failed_at_the_end():
    h, w = 60, 80
    frames = [np.zeros((h, w, 3), dtype=np.uint8)] * 2
    done = side_by_side([("a", frames, _Result(True, 0.1))], fps=10)[-1]
    failed = side_by_side([("a", frames, _Result(False, 0.1))], fps=10)[-1]
    fault = side_by_side([("a", frames, _Result(False, 20.0, fault=True))], fps=10)[-1]
    assert (done != failed).any() and (fault != failed).any()


def _schedule(skill):
    seg = {"skill": skill, "obj": 0, "start": 0.0, "end": 2.0, "outcome": "success"}
    return [[seg], [dict(seg)]]


def test_plot_schedules_stacks_one_panel_per_schedule(tmp_path):
    one = plot_schedules([(_schedule("push"), "ours")], tmp_path / "one.png", time_limit=20.0)
    two = plot_schedules([(_schedule("push"), "ours"), (_schedule("wait"), "sequential")], tmp_path / "two.png")
    h1, h2 = Image.open(one).size[1], Image.open(two).size[1]
    assert h2 > 1.5 * h1
    with pytest.raises(ValueError):
        plot_schedules([], tmp_path / "none.png")


def test_demo_arguments_are_checked_before_anything_runs():
    for bad in ({"episodes": 0}, {"width": 0}, {"height": -3}):
        with pytest.raises(ConfigError, match=">= 1"):
            DemoArgs(**bad)
    with pytest.raises(ConfigError, match="each method once"):
        DemoArgs(methods=("ours", "ours"))
    with pytest.raises(ConfigError, match="sides"):
        DemoArgs(objects=1, layouts="sides")
    assert DemoArgs().resolved_layouts() == "sides" and DemoArgs(objects=1).resolved_layouts() == "default"


@pytest.mark.slow
def test_demo_runs_the_first_episodes_of_eval_seed_0(tmp_path):
    """The shipped slot planners: the demo's episode is `tandem eval`'s first of seed 0, so its
    ED is the committed held-out record's (the test takes about 45 s)."""
    args = DemoArgs(episodes=1, width=32, height=24, out=str(tmp_path / "v.mp4"), json=str(tmp_path / "m.json"))
    run_demo(args)
    metrics = json.loads((tmp_path / "m.json").read_text())["methods"]
    for method in ("ours", "sequential"):
        with open(f"results/issue15/{method}_2obj_sides_records.jsonl") as f:
            first = json.loads(f.readline())
        assert (first["seed"], first["layout"]) == (0, 0)
        assert metrics[method]["ed"] == first["ed"] and metrics[method]["sr"] == float(first["success"])
    assert (tmp_path / "v.mp4").stat().st_size > 1000 and (tmp_path / "schedule.png").exists()
