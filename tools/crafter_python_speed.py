"""Speed of the stock crafter 1.8.3 package on this machine, for BENCHMARKS.md (run by
`cargo bench --bench crafter` next to the Rust figures).

Prints: `python_step_per_s X` (random policy, resets excluded), `python_reset_ms Y`.
"""
import sys
import time

import numpy as np
import crafter

steps = int(sys.argv[1]) if len(sys.argv) > 1 else 3000
env = crafter.Env(seed=0)
policy = np.random.RandomState(0)
env.reset()
t_step = 0.0
n = 0
resets = []
while n < steps:
    a = int(policy.randint(0, 17))
    t0 = time.perf_counter()
    _, _, done, _ = env.step(a)
    t_step += time.perf_counter() - t0
    n += 1
    if done:
        t0 = time.perf_counter()
        env.reset()
        resets.append(time.perf_counter() - t0)
while len(resets) < 3:
    t0 = time.perf_counter()
    env.reset()
    resets.append(time.perf_counter() - t0)
print(f'python_step_per_s {n / t_step:.1f}')
print(f'python_reset_ms {1000 * float(np.median(resets)):.1f}')
