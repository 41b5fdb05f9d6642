"""`hactvq export`: an episode store read back by the other tools' readers, LeRobot's own
`LeRobotDataset` (the `[export]` extra) and diffusion_policy's own `ReplayBuffer` (its
replay_buffer.py under zarr 2, in a venv of its own; a zarr 3 rendering of its read steps runs
here too, fast)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zarr

from hactvq.cli import main
from hactvq.data.export import JOINTS
from hactvq.data.store import EpisodeStore

from .conftest import doc_block

LENGTHS = (5, 7, 4)


def make_store(path: Path, images: bool = False) -> EpisodeStore:
    rng = np.random.default_rng(0)
    episodes = []
    for t in LENGTHS:
        ep = {
            k: rng.normal(size=(t, d)).astype(np.float32)
            for k, d in (("qpos", 14), ("qvel", 14), ("action", 14), ("env_state", 7))
        }
        if images:
            ep["images/top"] = rng.integers(0, 255, (t, 8, 10, 3), dtype=np.uint8)
        episodes.append(ep)
    store = EpisodeStore.from_episodes(
        episodes,
        {"speed": [0.8, 1.5, 2.0], "seed": [3, 4, 5], "success_step": [4, 6, 3]},
        {"fps": 50, "task": "transfer_cube", "dist": "uniform", "render": {}},
    )
    store.write(path)
    return EpisodeStore.open(path)


# ---------------------------------------------------------------------------- replay buffer


def copy_from_path(path: Path) -> dict:
    """What diffusion_policy's `ReplayBuffer.copy_from_path(path)` does with its default (numpy)
    backend, in diffusion_policy/common/replay_buffer.py (copy_from_path, copy_from_store,
    __init__): open the zarr 2 group read-only, load every array of `meta` and every member of
    `data`, then check `meta/episode_ends` and that each data array has its last end's frames."""
    src_root = zarr.open_group(
        zarr.storage.LocalStore(path, read_only=True), mode="r", zarr_format=2
    )
    meta = {
        k: (v[:] if v.shape else np.array(v))
        for k, v in src_root["meta"].members()
        if isinstance(v, zarr.Array)
    }
    data = {}
    for key, arr in src_root["data"].members():
        assert isinstance(arr, zarr.Array), f"data/{key} is a group: arr[:] would fail"
        data[key] = arr[:]
    assert "episode_ends" in meta
    for value in data.values():
        assert value.shape[0] == meta["episode_ends"][-1]
    return {"meta": meta, "data": data}


def test_replay_buffer_export_reads_back_as_diffusion_policy_does(tmp_path) -> None:
    store = make_store(tmp_path / "demos.zarr", images=True)
    out = tmp_path / "rb.zarr"
    assert (
        main(["export", "--format", "replay-buffer", "--store", str(store.path), "--out", str(out)])
        == 0
    )
    # zarr 2 on disk, compressed with what numcodecs 0.10 (diffusion_policy's pin) decodes
    assert (out / ".zgroup").is_file() and not list(out.rglob("zarr.json"))
    for meta in out.rglob(".zarray"):
        spec = json.loads(meta.read_text())
        assert spec["zarr_format"] == 2 and spec["compressor"]["id"] == "blosc", meta
    buf = copy_from_path(out)
    np.testing.assert_array_equal(buf["meta"]["episode_ends"], np.cumsum(LENGTHS))
    assert buf["meta"]["episode_ends"].dtype == np.int64
    for key in ("qpos", "qvel", "action", "env_state"):
        np.testing.assert_array_equal(buf["data"][key], store.data[key])
    np.testing.assert_array_equal(buf["data"]["top_image"], store.data["images/top"])
    np.testing.assert_array_equal(buf["meta"]["speed"], store.meta["speed"])
    assert zarr.open_group(str(out), mode="r", zarr_format=2).attrs["task"] == "transfer_cube"


ZARR2 = ("zarr==2.18.7", "numcodecs", "numpy")  # diffusion_policy's own zarr: 2 (it pins 2.12)
THIRD_PARTY = Path(__file__).parent / "third_party" / "diffusion_policy"
READ = """
import json, sys, zarr
sys.path.insert(0, sys.argv[2])
from replay_buffer import ReplayBuffer
out = {}
for backend, store in (("numpy", None), ("zarr", zarr.MemoryStore())):
    rb = ReplayBuffer.copy_from_path(sys.argv[1], store=store)
    out[backend] = {"backend": rb.backend, "n_episodes": rb.n_episodes,
                    "lengths": rb.episode_lengths.tolist(), "keys": sorted(rb.keys()),
                    "action_ep1": rb.get_episode(1)["action"].tolist(),
                    "top_image_sum": int(rb["top_image"][:].astype("int64").sum())}
print(json.dumps(out))
"""


def _zarr2_python() -> Path:
    """A venv with zarr 2, made once under ~/.cache/hactvq: zarr 2 and 3 cannot share one."""
    venv = Path.home() / ".cache" / "hactvq" / ("zarr2-" + "-".join(ZARR2).replace("=", ""))
    python = venv / "bin" / "python"
    if not (venv / ".done").is_file():
        subprocess.run([sys.executable, "-m", "venv", "--clear", str(venv)], check=True)
        subprocess.run([str(python), "-m", "pip", "install", "-q", *ZARR2], check=True)
        (venv / ".done").touch()
    return python


@pytest.mark.slow
def test_replay_buffer_export_loads_in_diffusion_policys_own_replay_buffer(tmp_path) -> None:
    # diffusion_policy's replay_buffer.py itself (tests/third_party/, unmodified), under zarr 2
    store = make_store(tmp_path / "demos.zarr", images=True)
    out = tmp_path / "rb.zarr"
    assert (
        main(["export", "--format", "replay-buffer", "--store", str(store.path), "--out", str(out)])
        == 0
    )
    res = subprocess.run(
        [str(_zarr2_python()), "-c", READ, str(out), str(THIRD_PARTY)],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr
    ep1 = slice(LENGTHS[0], LENGTHS[0] + LENGTHS[1])
    for backend, got in json.loads(res.stdout).items():
        assert got["backend"] == backend
        assert (got["n_episodes"], got["lengths"]) == (3, list(LENGTHS))
        assert {"qpos", "qvel", "action", "env_state", "top_image"} <= set(got["keys"])
        np.testing.assert_array_equal(np.float32(got["action_ep1"]), store.data["action"][ep1])
        assert got["top_image_sum"] == int(store.data["images/top"][:].astype(np.int64).sum())


def test_export_refuses_what_it_would_overwrite_or_cannot_read(tmp_path, capsys) -> None:
    store = make_store(tmp_path / "demos.zarr")
    out = tmp_path / "rb.zarr"
    out.mkdir()
    (out / "keep").write_text("mine")
    args = ["export", "--format", "replay-buffer", "--store", str(store.path), "--out", str(out)]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "exists" in err[0] and (out / "keep").read_text() == "mine"
    assert main([*args[:4], str(tmp_path / "nope.zarr"), "--out", str(tmp_path / "x")]) == 2
    assert "no such episode store" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    (tmp_path / "afile").write_text("")
    assert main([*args[:-1], str(tmp_path / "afile" / "rb.zarr")]) == 2  # under a file
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "afile/rb.zarr: cannot be written (Not a directory" in err[0], err


# ---------------------------------------------------------------------------- LeRobot


def _lerobot_reader(monkeypatch, tmp_path: Path):
    """LeRobot's `LeRobotDataset`, from the `[export]` extra (lerobot-dataset), opened through
    `read_lerobot` (its torchvision stand-in, data/export.py), put back after the test."""
    pytest.importorskip("ledataset", reason="pip install -e '.[export]' (lerobot-dataset)")
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))  # datasets' arrow cache
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")  # a file the reader misses is an error, no download
    if "torchvision" not in sys.modules:  # the stand-in goes again after the test
        monkeypatch.setitem(sys.modules, "torchvision", None)
    from hactvq.data.export import read_lerobot

    return read_lerobot


USAGE = "docs/usage.md"  # the exports' documentation (README.md links it)


def test_the_docs_lerobot_read_back_runs_as_written(tmp_path, monkeypatch, capsys) -> None:
    """docs/usage.md "Exports": `hactvq export --format lerobot ... --out lerobot_ds`, then its
    python block, in a fresh folder: LeRobot's own reader prints the export's episodes and
    frames."""
    store = make_store(tmp_path / "demos.zarr")
    monkeypatch.chdir(tmp_path)
    assert (
        main(["export", "--format", "lerobot", "--store", str(store.path), "--out", "lerobot_ds"])
        == 0
    )
    capsys.readouterr()
    _lerobot_reader(monkeypatch, tmp_path)
    exec(compile(doc_block(USAGE, "## Exports"), USAGE, "exec"), {})
    assert capsys.readouterr().out.split()[:3] == ["3", str(sum(LENGTHS)), "50"]
    if not hasattr(sys.modules["torchvision"], "__file__"):  # the stand-in says what it is
        with pytest.raises(RuntimeError, match=r"torchvision\..* is not importable here"):
            sys.modules["torchvision"].transforms.v2.Resize(8)


def test_lerobot_export_loads_in_lerobots_reader(tmp_path, monkeypatch) -> None:
    store = make_store(tmp_path / "demos.zarr")
    out = tmp_path / "lerobot"
    assert (
        main(["export", "--format", "lerobot", "--store", str(store.path), "--out", str(out)]) == 0
    )
    read_lerobot = _lerobot_reader(monkeypatch, tmp_path)
    from ledataset.datasets.lerobot_dataset import CODEBASE_VERSION

    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["codebase_version"] == CODEBASE_VERSION
    ds = read_lerobot(out, "hactvq/transfer_cube-uniform")
    assert (ds.num_episodes, ds.num_frames, ds.fps) == (3, sum(LENGTHS), 50)
    assert ds.meta.names["observation.state"] == JOINTS
    starts = np.concatenate([[0], np.cumsum(LENGTHS)[:-1]])
    for i in (0, 5, 6, 15):
        item = ds[i]
        e = int(np.searchsorted(np.cumsum(LENGTHS), i, side="right"))
        assert item["episode_index"].item() == e and item["frame_index"].item() == i - starts[e]
        assert item["timestamp"].item() == pytest.approx((i - starts[e]) / 50)
        assert item["task"] == "transfer_cube"
        for key, name in (
            ("qpos", "observation.state"),
            ("qvel", "observation.velocity"),
            ("env_state", "observation.environment_state"),
            ("action", "action"),
        ):
            np.testing.assert_array_equal(item[name].numpy(), store.data[key][i])
    eps = ds.meta.episodes
    assert list(eps["length"]) == list(LENGTHS) and list(eps["speed"]) == pytest.approx(
        [0.8, 1.5, 2.0]
    )
    np.testing.assert_allclose(
        ds.meta.stats["action"]["mean"], store.data["action"].mean(0), rtol=1e-6
    )


def test_lerobot_export_of_images_needs_no_images(tmp_path, capsys) -> None:
    store = make_store(tmp_path / "demos.zarr", images=True)
    base = ["export", "--format", "lerobot", "--store", str(store.path), "--out"]
    assert main([*base, str(tmp_path / "a")]) == 2
    assert "--no-images" in capsys.readouterr().err and not (tmp_path / "a").exists()
    assert main([*base, str(tmp_path / "b"), "--no-images"]) == 0
    assert json.loads((tmp_path / "b" / "meta" / "info.json").read_text())["total_frames"] == 16
