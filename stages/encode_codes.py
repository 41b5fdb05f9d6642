"""encode_codes@{task}-{dist}-{model}-{seed}: the frozen encoders' codes of every training frame."""

from __future__ import annotations

from hactvq.experiment.encode import code_usage, encode_codes
from hactvq.paths import Paths
from hactvq.stage import StageContext, main


def encode(ctx: StageContext) -> dict[str, float]:
    paths = Paths(**ctx.keys)
    codes = encode_codes(ctx.params, paths)
    codes.write(paths.codes)
    usage = code_usage(codes)
    ctx.write_metrics(paths.train_metrics("encode_codes"), {"frames": codes.n_frames, **usage})
    ctx.tracker.log_metrics({k: v for k, v in usage.items() if not k.endswith("histogram")})
    ctx.tracker.log_dict(usage, "code_usage.json")
    return {"frames": codes.n_frames, **{k: v for k, v in usage.items() if "hist" not in k}}


if __name__ == "__main__":
    main("encode_codes", encode, keys=("task", "dist", "model", "train_seed"))
