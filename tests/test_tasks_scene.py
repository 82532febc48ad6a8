"""Task specs and seeded scenes: determinism, the empty slot, rig round trip, sane placement."""

from __future__ import annotations

import numpy as np
import pytest

from agrt.config import load_rig
from agrt.errors import ConfigError
from agrt.tasks.scene import episode_rig, sample_scene, write_rig
from agrt.tasks.spec import load_task

TASKS = ("book", "bread", "pour")


def _inside(p, box) -> bool:
    T = box.pose.T()
    q = T[:3, :3].T @ (np.asarray(p) - T[:3, 3])
    return bool(np.all(np.abs(q) <= np.asarray(box.size_m) / 2))


@pytest.mark.parametrize("name", TASKS)
def test_same_seed_same_scene_other_seed_other_scene(name):
    task = load_task(name)
    a, b, c = sample_scene(task, 7), sample_scene(task, 7), sample_scene(task, 8)
    assert np.allclose(a.T_world_target, b.T_world_target) and [x.name for x in a.boxes] == [x.name for x in b.boxes]
    assert not np.allclose(a.T_world_target, c.T_world_target)


def test_book_leaves_out_exactly_the_book_of_the_empty_slot():
    task = load_task("book")
    seen = set()
    for seed in range(40):
        sc = sample_scene(task, seed)
        books = {b.name for b in sc.boxes if b.name.startswith("book_")}
        assert len(books) == 3 and f"book_{sc.target_index}" not in books
        seen.add(sc.target_index)
    assert seen == {0, 1, 2, 3}  # every slot is drawn


@pytest.mark.parametrize("name", TASKS)
def test_random_offsets_stay_within_the_stated_ranges(name):
    task = load_task(name)
    nominal = task.fixture.pose.T()[:2, 3]
    r = task.fixture.random
    for seed in range(30):
        d = sample_scene(task, seed).T_world_fixture[:2, 3] - nominal
        assert abs(d[0]) <= r.x_m + 1e-12 and abs(d[1]) <= r.y_m + 1e-12


@pytest.mark.parametrize("name", TASKS)
def test_object_start_and_target_are_free_of_scene_boxes(name):
    task = load_task(name)
    start = task.object.start.T()[:3, 3]
    for seed in range(20):
        sc = sample_scene(task, seed)
        assert not any(_inside(start, b) for b in sc.boxes), f"seed {seed}: object starts inside a box"
        assert not any(_inside(sc.T_world_target[:3, 3], b) for b in sc.boxes), f"seed {seed}: target in a box"


@pytest.mark.parametrize("robot", ["ur5", "flexiv_rizon4"])
def test_episode_rig_round_trips_and_carries_the_task(robot, tmp_path):
    task = load_task("book")
    sc = sample_scene(task, 3)
    rig = episode_rig(load_rig(None, manipulator=robot), task, sc)
    back = load_rig(write_rig(rig, tmp_path / "rig.yaml"))
    assert back.task.name == "book" and back.task.neck_home_rad == task.neck_home_rad
    names = {o.name for o in back.obstacles}
    assert "neck_pedestal" in names and {b.name for b in sc.boxes} <= names


def test_unknown_task_names_the_known_ones():
    with pytest.raises(ConfigError, match="known tasks: .*book.*bread.*pour"):
        load_task("laundry")


def test_task_file_with_an_unknown_key_is_refused(tmp_path):
    from agrt.tasks.spec import TASKS_DIR

    src = tmp_path / "src.yaml"
    src.write_text((TASKS_DIR / "book.yaml").read_text() + "\nshelf_colour: red\n")
    with pytest.raises(ConfigError, match="shelf_colour"):
        load_task(src)
