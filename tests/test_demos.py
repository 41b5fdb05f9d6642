"""generate_demos' library: seeded, reproducible to the bit, and strict about its input."""

from __future__ import annotations

import numpy as np
import pytest

from hactvq.data.demos import DemoSpec, generate
from hactvq.data.store import EpisodeStore

RENDER = {"shadows": False, "multisamples": 0, "fovy": {}}


def _gen(**kw):
    args = dict(
        task="transfer_cube",
        dist_name="uniform",
        dist={"kind": "uniform", "low": 0.8, "high": 2.0},
        n_episodes=2,
        seed=3,
        max_attempts=3,
        cameras=(),
        image_hw=None,
        hold_steps=5,
        render=RENDER,
        n_workers=1,
        settle_steps=20,
    )
    args.update(kw)
    return generate(DemoSpec(**args))


def test_same_seed_gives_bit_identical_stores(tmp_path) -> None:
    a, summary = _gen(cameras=["top"], image_hw=(24, 32))
    b, _ = _gen(cameras=["top"], image_hw=(24, 32))
    a.write(tmp_path / "a.zarr")
    b.write(tmp_path / "b.zarr")
    ra, rb = EpisodeStore.open(tmp_path / "a.zarr"), EpisodeStore.open(tmp_path / "b.zarr")
    assert sorted(ra.data) == ["action", "env_state", "images/top", "qpos", "qvel"]
    for k in ra.data:
        assert ra.data[k].tobytes() == rb.data[k].tobytes(), k
    for k in ("speed", "seed", "success_step"):
        np.testing.assert_array_equal(ra.meta[k], rb.meta[k])
    files = sorted(
        p.relative_to(tmp_path / "a.zarr") for p in (tmp_path / "a.zarr").rglob("*") if p.is_file()
    )
    for rel in files:
        assert (tmp_path / "a.zarr" / rel).read_bytes() == (tmp_path / "b.zarr" / rel).read_bytes()
    assert summary["episodes"] == 2 and summary["rejected"] == 0
    assert ra.attrs["render"] == RENDER and ra.attrs["mujoco_version"]
    assert list(ra.meta["seed"]) == [3, 4]
    lengths = ra.episode_lengths
    speeds = ra.meta["speed"]
    assert np.all((speeds >= 0.8) & (speeds <= 2.0))
    # Faster episodes are shorter: T = ceil(400 / v) + hold.
    np.testing.assert_array_equal(lengths, np.ceil(400 / speeds).astype(int) + 5)
    assert np.all(ra.meta["success_step"] < lengths)


def test_worker_count_does_not_change_the_data() -> None:
    one, _ = _gen(n_workers=1)
    two, _ = _gen(n_workers=2)
    for k in one.data:
        np.testing.assert_array_equal(one.data[k], two.data[k])


def test_demos_start_from_the_settled_scene() -> None:
    """Row 0 of every episode is the scene after settling, recorded with the store."""
    from hactvq.envs.sim import AlohaSim

    store, _ = _gen()
    assert store.attrs["settle_steps"] == 20
    sim = AlohaSim("transfer_cube", settle_steps=20)
    for e, seed in enumerate(store.meta["seed"]):
        first = store.episode(e)["env_state"][0]
        want = sim.reset(seed=int(seed))["env_state"].astype(np.float32)
        np.testing.assert_array_equal(first, want)
        assert first[2] == pytest.approx(0.02, abs=1e-4)  # resting on the table, not at 5 cm
    sim.close()
    unsettled, _ = _gen(settle_steps=0)
    assert unsettled.attrs["settle_steps"] == 0
    assert unsettled.episode(0)["env_state"][0][2] == np.float32(0.05)  # as drawn


@pytest.mark.parametrize(
    ("kw", "needle"),
    [
        ({"n_episodes": 0}, "n_episodes"),
        ({"task": "fold_laundry"}, "fold_laundry"),
        ({"cameras": ["ceiling"], "image_hw": (24, 32)}, "ceiling"),
        ({"dist": {"kind": "uniform", "low": 2.0, "high": 1.0}}, "low"),
        ({"dist": {"kind": "const", "speed": -1.0}}, "speed"),
        ({"settle_steps": -1}, "settle_steps"),
    ],
)
def test_bad_input_names_the_field(kw: dict, needle: str) -> None:
    with pytest.raises(ValueError, match=needle):
        _gen(**kw)
