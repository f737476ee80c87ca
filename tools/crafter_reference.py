"""Reference harness: runs the real crafter 1.8.3 (with the insertion-order despawn patch of
spec crafter.md §2.4, which makes it deterministic) and prints per-step digests, so the Rust
port can be checked in lockstep.

    python tools/crafter_reference.py --seeds 0 1 2 --steps 2000

For each seed: `Env(seed=s)`, reset, then `steps` steps of a random policy
(`np.random.RandomState(1_000_003 * s + 7).randint(0, 17)` per step), resetting the same Env
after every `done` (so episodes 2, 3, … of the seed follow). Output, one line each:

    seed S
    reset OBS_MD5 SEM_MD5
    step ACTION REWARD DONE OBS_MD5 SEM_MD5 ACHIEVEMENTS(22, comma) INVENTORY(16, comma) X,Y

REWARD is `repr(float)` (exact). After a `done` step a `reset` line follows.
"""
import argparse
import hashlib
import sys

import numpy as np
import crafter
from crafter import env as envmod

_orig = envmod.Env._balance_object


def _ordered(self, chunk, objs, *args):
    order = {id(o): i for i, o in enumerate(self._world._objects) if o}  # insertion order
    return _orig(self, chunk, sorted(objs, key=lambda o: order[id(o)]), *args)


envmod.Env._balance_object = _ordered


def md5(a):
    return hashlib.md5(np.ascontiguousarray(a).tobytes()).hexdigest()


def main():
    p = argparse.ArgumentParser()
    p.add_argument('--seeds', type=int, nargs='+', required=True)
    p.add_argument('--steps', type=int, default=2000)
    p.add_argument('--length', type=int, default=10000, help='episode limit; 0 = none')
    args = p.parse_args()
    assert crafter.__version__ == '1.8.3' if hasattr(crafter, '__version__') else True
    out = sys.stdout
    for seed in args.seeds:
        env = crafter.Env(seed=seed, length=args.length or None)
        policy = np.random.RandomState(1_000_003 * seed + 7)
        out.write(f'seed {seed}\n')
        obs = env.reset()
        out.write(f'reset {md5(obs)} {md5(env._sem_view())}\n')
        for _ in range(args.steps):
            action = int(policy.randint(0, 17))
            obs, reward, done, info = env.step(action)
            ach = ','.join(str(v) for v in info['achievements'].values())
            inv = ','.join(str(v) for v in info['inventory'].values())
            pos = f"{int(info['player_pos'][0])},{int(info['player_pos'][1])}"
            out.write(f'step {action} {reward!r} {int(done)} {md5(obs)} {md5(info["semantic"])} {ach} {inv} {pos}\n')
            if done:
                obs = env.reset()
                out.write(f'reset {md5(obs)} {md5(env._sem_view())}\n')
        out.flush()


if __name__ == '__main__':
    main()
