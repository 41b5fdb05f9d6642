"""Does a trained image ACT read its camera? (reports/throughput/README.md, "Images")

    python scripts/probe_image.py WORKDIR [FRAME]

WORKDIR is a scripts/closed_loop_image.sh folder. On 15 episodes (10 held out), at FRAME
steps after each start (default 40): the first predicted action from the episode's own image,
and from the next episode's image with the same joint positions. If swapping the image barely
moves the action while the demonstrations' actions differ, the policy ignores the image.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
import zarr

import hactvq


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("workdir", type=Path, help="a scripts/closed_loop_image.sh folder")
    ap.add_argument(
        "frame",
        type=int,
        nargs="?",
        default=40,
        help="steps after each episode's start (default 40)",
    )
    return ap


def main(argv: list[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    work, t = args.workdir, args.frame
    torch.set_num_threads(1)
    policy = hactvq.load_policy(
        work / "models/transfer_cube-uniform-act-s0", params=work / "params.yaml"
    )
    store = zarr.open_group(work / "data/labeled/transfer_cube-uniform.zarr", mode="r")
    ends = store["meta/episode_ends"][:]
    starts = np.r_[0, ends[:-1]]
    images, qpos, action = store["data/images/top"], store["data/qpos"], store["data/action"]

    def act(image: np.ndarray, q: np.ndarray) -> np.ndarray:
        policy.reset()
        x = torch.from_numpy(image[None, None]).permute(0, 1, 4, 2, 3).float() / 255
        obs = {"qpos": torch.as_tensor(q[None], dtype=torch.float32), "images": x}
        return policy.select_action(obs).numpy()[0]

    eps = [*range(90, 100), *range(5)]
    frames = [int(starts[e]) + t for e in eps]
    own = np.array([act(images[f], qpos[f]) for f in frames])
    swapped = np.array(
        [act(images[frames[(i + 1) % len(frames)]], qpos[f]) for i, f in enumerate(frames)]
    )
    demo = np.array([action[f] for f in frames])
    print(
        f"frame {t}: |own - demo| {np.abs(own - demo).mean():.4f}, "
        f"|demo - demo mean| {np.abs(demo - demo.mean(0)).mean():.4f}, "
        f"|own - swapped image| {np.abs(own - swapped).mean():.5f}, "
        f"|demo - next demo| {np.abs(demo - np.roll(demo, -1, 0)).mean():.4f}"
    )


if __name__ == "__main__":
    main()
