"""Rollout videos: (T, H, W, 3) uint8 frames -> H.264 mp4, written atomically."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hactvq.io import atomic_path


def write_video(path: str | Path, frames: np.ndarray, fps: float) -> Path:
    """Encode ``frames`` (T, H, W, 3) uint8 as an mp4 at ``fps``; returns ``path``.

    Odd frame sizes are padded by one black row/column (yuv420p needs even sizes), instead of
    imageio's default resize to a multiple of 16, which would blur 120x160 frames.
    """
    import imageio_ffmpeg

    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8 or not len(frames):
        raise ValueError(
            f"video frames must be a non-empty (T, H, W, 3) uint8 array, got "
            f"{frames.shape} {frames.dtype}"
        )
    if not fps > 0:
        raise ValueError(f"video fps must be > 0, got {fps!r}")
    _, h, w, _ = frames.shape
    if h % 2 or w % 2:
        frames = np.pad(frames, ((0, 0), (0, h % 2), (0, w % 2), (0, 0)))
    path = Path(path)
    with atomic_path(path) as tmp:
        # The temporary name has no .mp4 suffix, so the container is named explicitly (imageio's
        # own writer refuses such a name; its ffmpeg wrapper does not).
        writer = imageio_ffmpeg.write_frames(
            str(tmp),
            (frames.shape[2], frames.shape[1]),
            fps=float(fps),
            codec="libx264",
            pix_fmt_out="yuv420p",
            macro_block_size=1,
            ffmpeg_log_level="error",
            output_params=["-f", "mp4"],
        )
        writer.send(None)  # start the encoder
        try:
            for frame in frames:
                writer.send(np.ascontiguousarray(frame))
        finally:
            writer.close()
    return path


def read_video(path: str | Path) -> np.ndarray:
    """Decode an mp4 back to (T, H, W, 3) uint8 (tests and spot checks)."""
    import imageio.v2 as imageio

    return np.stack(imageio.mimread(path, format="FFMPEG", memtest=False))
