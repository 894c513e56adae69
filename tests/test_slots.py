"""Staging slots: two boxes of the full size range stand at once, each graspable beside the other.

Grasp poses are the bimanual skills' own (``tandem.skills.bimanual.pregrasp_targets``: a pad at
the middle of each y face, at grasp height), touching the face and opened to the pre-grasp
and widest gaps. Both arms must reach them by inverse kinematics with the other slot's box in
place, and then no part of either arm may touch that box or the bin.
"""

from __future__ import annotations

import itertools
from types import SimpleNamespace

import mujoco
import numpy as np
import pytest

from tandem.config import ConfigError, PhysicsConfig, SceneConfig
from tandem.control.ik import solve_pad_pose
from tandem.envs.box_pose import box_extent_along
from tandem.sim import constants as C
from tandem.sim.scene import build_model
from tandem.skills.bimanual import GraspConfig, pregrasp_targets

SCENE = SceneConfig(n_boxes=2)
GAPS = (0.0, 0.03, GraspConfig().open_gap)
"""Pad offsets outside the face, m: touching, bi_pick_place's pre-grasp, the widest opening."""
YAWS = (-np.pi / 4, -0.3, 0.0, 0.3, np.pi / 4)
CLEAR = 0.002
"""Least distance, m, from any arm geom to the neighbour box or the bin, and between the boxes."""


def _sizes(scene: SceneConfig) -> list[tuple[float, float, float]]:
    """The corners of the box size range: footprint x, y and height."""
    return list(itertools.product(scene.box_footprint, scene.box_footprint, scene.box_height))


class _Scene:
    """The two-box model with boxes placed at will, and distances between geoms."""

    def __init__(self, scene: SceneConfig):
        self.m = build_model(scene, PhysicsConfig())
        self.d = mujoco.MjData(self.m)
        self.box = [self.m.geom(C.box_geom(k)).id for k in range(2)]
        self.arm = {a: [g for g in range(self.m.ngeom) if self.m.geom(g).name.startswith(f"{a}/")] for a in C.ARMS}
        self.bin = [self.m.geom(n).id for n in C.BIN_GEOMS]

    def place(self, k: int, xy, size, yaw: float) -> None:
        half = np.asarray(size) / 2
        g = self.box[k]
        self.m.geom_size[g] = half
        self.m.geom_rbound[g] = np.linalg.norm(half)
        self.m.geom_aabb[g, 3:] = half
        adr = self.m.jnt_qposadr[self.m.joint(C.box_joint(k)).id]
        self.d.qpos[adr : adr + 3] = [xy[0], xy[1], half[2]]
        self.d.qpos[adr + 3 : adr + 7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]

    def distance(self, geoms, others) -> tuple[float, str]:
        """Least signed distance between two geom sets (after kinematics), m, and the pair."""
        mujoco.mj_kinematics(self.m, self.d)
        best = (np.inf, "")
        for g, o in itertools.product(geoms, others):
            dist = mujoco.mj_geomDistance(self.m, self.d, g, o, 0.5, None)
            if dist < best[0]:
                best = (dist, f"{self.m.geom(g).name} / {self.m.geom(o).name}")
        return best


def _grasp_poses(xy, size, yaw: float, gap: float) -> tuple[np.ndarray, np.ndarray]:
    """The bimanual skills' pad poses beside a box: positions [2, 3] (left, right), yaws [2]."""
    obs = {
        "box_pos": np.array([[[xy[0], xy[1], size[2] / 2]]]),
        "box_yaw": np.array([[yaw]]),
        "box_size": np.array([[size]]),
    }
    pos, pad_yaw = pregrasp_targets(SimpleNamespace(obs=obs), gap=gap)
    return pos[0], pad_yaw[0]


def _fits(scene: SceneConfig, a_size, a_yaw, b_size, b_yaw) -> bool:
    """The slot rule: x extents of neighbouring boxes leave ``staging_gap`` between them."""
    (x0, _), (x1, _) = scene.staging_slots[:2]
    ext = box_extent_along(np.array([a_size, b_size]), np.array([a_yaw, b_yaw]), 0.0)
    return ext.sum() + scene.staging_gap <= x1 - x0 + 1e-9


def _grasp_problems(scene: SceneConfig) -> list[str]:
    """Every (slot, box, neighbour, gap, arm) whose grasp pose fails; [] when all hold."""
    sim = _Scene(scene)
    slots = scene.staging_slots
    big = (scene.box_footprint[1], scene.box_footprint[1], scene.box_height[1])
    neighbours = [(big, 0.0), (big, np.pi / 4)]
    problems = []
    for k, size, yaw, (n_size, n_yaw) in itertools.product((0, 1), _sizes(scene), YAWS, neighbours):
        # Every box at any yaw beside the largest aligned one is promised; a turned neighbour
        # only where the two fit (both turned far from a lifting yaw may not).
        if n_yaw != 0.0 and not _fits(scene, size, yaw, n_size, n_yaw):
            continue
        sim.place(k, slots[k], size, yaw)
        sim.place(1 - k, slots[1 - k], n_size, n_yaw)
        where = f"slot {k} box {size} yaw {yaw:+.2f}, neighbour yaw {n_yaw:+.2f}"
        dist, pair = sim.distance([sim.box[k]], [sim.box[1 - k], *sim.bin])
        if dist < CLEAR:
            problems.append(f"{where}: boxes {pair} {dist:.4f} m apart")
        for gap in GAPS:
            pos, pad_yaw = _grasp_poses(slots[k], size, yaw, gap)
            for a, arm in enumerate(C.ARMS):
                if not solve_pad_pose(sim.m, sim.d, arm, pos[a], pad_yaw[a]):
                    problems.append(f"{where}, gap {gap}: {arm} pad pose {np.round(pos[a], 3)} unreachable")
                    continue
                dist, pair = sim.distance(sim.arm[arm], [sim.box[1 - k], *sim.bin])
                if dist < CLEAR:
                    problems.append(f"{where}, gap {gap}: {arm} arm {pair} {dist:.4f} m apart")
    return problems


def test_both_slots_hold_boxes_graspable_beside_each_other():
    problems = _grasp_problems(SCENE)
    assert not problems, f"{len(problems)} failed grasp poses, e.g. {problems[:5]}"


def test_grasp_check_fails_beyond_the_far_arms_reach():
    """The check itself: a far slot 5 cm beyond the measured IK limit fails it."""
    far = SceneConfig(n_boxes=2, staging_slots=(SCENE.staging_slots[0], (0.53, 0.0)))
    assert any("unreachable" in p for p in _grasp_problems(far))


def test_the_rule_pairs_every_box_with_an_aligned_largest_one_and_not_two_turned():
    big = (0.3, 0.3, 0.16)
    assert _fits(SCENE, big, np.pi / 4, big, 0.0)
    assert not _fits(SCENE, big, np.pi / 4, big, np.pi / 4)


def test_slots_sit_outside_the_bin_and_on_the_table_for_a_box_at_any_yaw():
    r = SCENE.box_radius_max
    bin_edge = SCENE.bin_center[0] + SCENE.bin_inner / 2 + SCENE.bin_wall_thickness
    assert SCENE.staging_slots[0][0] - r >= bin_edge + SCENE.staging_gap
    assert SCENE.staging_slots[-1][0] + r <= SCENE.table_x[1]
    assert len(SCENE.staging_slots) == 2


@pytest.mark.parametrize(
    "slots, match",
    [
        (((0.14, 0.0),), "at least two"),
        (((0.14, 0.0), (0.45, 0.0)), "at least 0.3671 m beyond"),
        (((0.51, 0.0), (0.14, 0.0)), "in order of x"),
        (((0.10, 0.0), (0.51, 0.0)), "clear of the bin"),
        (((0.14, 0.05), (0.51, 0.0)), "y = 0"),
        (((0.14, 0.0), (0.60, 0.0)), "on the table"),
    ],
)
def test_bad_slots_are_refused_by_name(slots, match):
    with pytest.raises(ConfigError, match=match) as e:
        SceneConfig(staging_slots=slots)
    assert "scene.staging_slots" in str(e.value)


def test_slots_round_trip_through_json(tmp_path):
    from tandem.config import load_config, save_config

    save_config(SCENE, tmp_path / "scene.json")
    back = load_config(SceneConfig, tmp_path / "scene.json")
    assert back == SCENE and hash(back.staging_slots) == hash(SCENE.staging_slots)


def test_scene_plot_draws_the_slots(tmp_path, monkeypatch):
    from tandem.viz import scene_plot

    drawn = []
    monkeypatch.setattr(scene_plot.plt, "close", lambda fig: drawn.extend(fig.axes[0].texts))
    scene_plot.plot_scene(SCENE, tmp_path / "scene.png")
    assert (tmp_path / "scene.png").stat().st_size > 0
    assert [t.get_text() for t in drawn if t.get_text().startswith("slot")] == ["slot 0", "slot 1"]
