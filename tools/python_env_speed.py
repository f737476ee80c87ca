"""The plain Python loop that `cargo bench --bench envs` compares the bridge against: the
worker's own environment classes (tools/env_worker.py) stepped in-process, no pipe.

    python tools/python_env_speed.py crafter|atari:GAME STEPS

Prints `step_only_per_s X` (random policy, resets excluded) and `with_resets_per_s Y`.
"""
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import env_worker  # noqa: E402  (first: it limits numpy's BLAS threads, as in a worker)
import numpy as np  # noqa: E402

kind, steps = sys.argv[1], int(sys.argv[2])
if kind == "crafter":
    env = env_worker.CrafterWorker(0, 10_000)
else:
    env = env_worker.AtariWorker(kind.split(":", 1)[1], 0)
n_actions = len(env.actions)
policy = np.random.RandomState(0)
env.reset(None)
t_step = 0.0
t0_all = time.perf_counter()
for _ in range(steps):
    a = int(policy.randint(0, n_actions))
    t0 = time.perf_counter()
    _, done, _, _ = env.step(a)
    t_step += time.perf_counter() - t0
    if done:
        env.reset(None)
t_all = time.perf_counter() - t0_all
print(f"step_only_per_s {steps / t_step:.1f}")
print(f"with_resets_per_s {steps / t_all:.1f}")
