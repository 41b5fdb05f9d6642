"""Seeded closed-loop rollouts of a policy in the task's simulator (torch and gymnasium).

```
rollout.py       evaluate_policy: batched rollouts of a policy under a RolloutSpec
rollout_env.py   RolloutSpec and one evaluation episode's env (no torch: env subprocesses)
video.py         rollout videos (mp4)
```

What a rollout did (EpisodeResult) and everything computed from it (the eval JSON, the
report) live in hactvq.reporting, which imports neither torch nor the simulator. Import the
module you need: this file imports nothing.
"""
