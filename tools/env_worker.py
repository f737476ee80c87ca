#!/usr/bin/env python3
"""One environment behind a pipe, for emerald-wgpu's `envs::python` (stock Crafter, Atari/ALE).

Started by the Rust driver (`src/envs/python/`), which embeds this file and writes it next to
its venv; it can also be run by hand for debugging:

    python tools/env_worker.py crafter --seed 0
    python tools/env_worker.py atari --game breakout --seed 0

Protocol (version 1), every integer and float little-endian. Each message in either
direction is one frame: u32 body length, then the body; the body's first byte is its tag.

Requests (driver -> worker, on stdin):
    b"R" u8 has_seed u64 seed   reset (re-seed first when has_seed = 1)
    b"S" u32 action             step
    b"Q"                        close: the worker exits with status 0

Replies (worker -> driver, on stdout):
    b"H" hello, sent once at start-up:
         u16 version, u16 height, u16 width, u16 channels, u16 num_actions, u8 kind
         (0 crafter, 1 atari), then three name lists (actions, achievements, inventory),
         each u16 count and per name u16 length + UTF-8 bytes
    b"O" after a reset:  obs, info
    b"T" after a step:   f64 reward, u8 done, u8 terminal (1: the episode ended by death or
                         game over, 0: not ended or cut by the time limit), obs, info
    b"E" error: UTF-8 message (a bad request; the worker goes on)
where obs is height*width*channels bytes (row-major, RGB) and info is
    u32 achievement counts (one per achievement name), i32 inventory counts (one per
    inventory name), i32 x, i32 y (Crafter's player position, 0 0 for Atari),
    i32 lives (-1 when the game has none), f64 raw score of the episode so far,
    u32 frames of the episode so far (emulator frames for Atari, steps for Crafter).

Everything else the worker or its libraries print goes to stderr: file descriptor 1 is
pointed at 2 at start-up and the protocol uses a private copy of the original stdout.
"""

import argparse
import os
import struct
import sys

# One worker per env: numpy's BLAS must not start a thread per core in each of them.
for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

VERSION = 1
KIND_CRAFTER = 0
KIND_ATARI = 1


def _names(names):
    out = [struct.pack("<H", len(names))]
    for n in names:
        b = n.encode()
        out.append(struct.pack("<H", len(b)) + b)
    return b"".join(out)


class CrafterWorker:
    """Stock crafter 1.8.3: 64x64 RGB, 17 actions, reward on, 10 000-step episodes."""

    kind = KIND_CRAFTER

    def __init__(self, seed, length):
        import crafter  # noqa: F401  (fail early with the import error)

        self.crafter = crafter
        self.length = length
        self.env = None
        self.seed = seed
        self.make(seed)
        self.actions = list(self.env.action_names)
        # The order of crafter's info dicts (data.yaml order).
        self.achievement_names = sorted(
            k for k in crafter.constants.achievements
        )
        self.inventory_names = list(crafter.constants.items.keys())
        self.shape = (64, 64, 3)
        self.score = 0.0
        self.frames = 0
        self.info = None

    def make(self, seed):
        self.env = self.crafter.Env(
            area=(64, 64), view=(9, 9), size=(64, 64), reward=True,
            length=self.length, seed=seed,
        )

    def info_block(self):
        info = self.info
        if info is None:
            ach = [0] * len(self.achievement_names)
            inv = [self.env._player.inventory[k] for k in self.inventory_names]
            pos = self.env._player.pos
        else:
            ach = [info["achievements"][k] for k in self.achievement_names]
            inv = [info["inventory"][k] for k in self.inventory_names]
            pos = info["player_pos"]
        return (
            struct.pack("<%dI" % len(ach), *ach)
            + struct.pack("<%di" % len(inv), *inv)
            + struct.pack("<iiidI", int(pos[0]), int(pos[1]), -1, self.score, self.frames)
        )

    def reset(self, seed):
        if seed is not None:
            self.make(seed)
        obs = self.env.reset()
        self.score, self.frames, self.info = 0.0, 0, None
        return obs.tobytes()

    def step(self, action):
        obs, reward, done, info = self.env.step(action)
        self.score += reward
        self.frames += 1
        self.info = info
        terminal = done and info["discount"] == 0
        return float(reward), bool(done), bool(terminal), obs.tobytes()


def _area_weights(n_in, n_out):
    """(n_out, n_in) box-filter weights: the share of each input cell in each output cell
    (cv2.INTER_AREA's rule for shrinking)."""
    import numpy as np

    s = n_in / n_out
    w = np.zeros((n_out, n_in), dtype=np.float64)
    for i in range(n_out):
        lo, hi = i * s, (i + 1) * s
        for r in range(int(lo), min(n_in, int(np.ceil(hi)))):
            w[i, r] = min(hi, r + 1) - max(lo, r)
    return (w / s).astype(np.float32)


class AtariWorker:
    """ALE with TWISTER's settings (gym AtariPreprocessing): frame skip 4 with the max of the
    last two frames, 1..30 no-ops at reset, no sticky actions, the minimal action set, no
    life-loss terminal, 108 000 emulator frames per episode, 64x64 RGB by area averaging."""

    kind = KIND_ATARI

    def __init__(self, game, seed, size=64, frame_skip=4, noop_max=30, max_frames=108_000):
        import numpy as np
        import ale_py
        from ale_py import ALEInterface, roms

        self.np = np
        if hasattr(ale_py, "LoggerMode"):
            ALEInterface.setLoggerMode(ale_py.LoggerMode.Error)
        self.ale = ALEInterface()
        self.ale.setInt("random_seed", seed % (2**31))
        self.ale.setFloat("repeat_action_probability", 0.0)
        self.ale.setInt("frame_skip", 1)
        self.ale.setInt("max_num_frames_per_episode", 0)
        self.ale.loadROM(roms.get_rom_path(game))
        self.game = game
        self.minimal = list(self.ale.getMinimalActionSet())
        self.actions = [str(a).split(".")[-1] for a in self.minimal]
        self.achievement_names = []
        self.inventory_names = []
        self.size = size
        self.frame_skip = frame_skip
        self.noop_max = noop_max
        self.max_frames = max_frames
        h, w, _ = self.ale.getScreenRGB().shape
        self.wy = _area_weights(h, size)  # (64, 210)
        # Columns and channels in one matrix: (w*3, 64*3), channel c of column x to (j, c).
        self.kx = np.kron(_area_weights(w, size).T, np.eye(3, dtype=np.float32))
        self.shape = (size, size, 3)
        self.rng = np.random.default_rng(seed)
        self.buf = [np.zeros((h, w, 3), np.uint8), np.zeros((h, w, 3), np.uint8)]
        self.score = 0.0
        self.frames = 0

    def seed(self, seed):
        self.ale.setInt("random_seed", seed % (2**31))
        self.ale.loadROM(__import__("ale_py").roms.get_rom_path(self.game))
        self.rng = self.np.random.default_rng(seed)

    def obs(self):
        np = self.np
        img = np.maximum(self.buf[0], self.buf[1]).astype(np.float32)
        h, w, c = img.shape
        out = (self.wy @ img.reshape(h, w * c)) @ self.kx  # (64, 64*3)
        return np.clip(np.rint(out), 0, 255).astype(np.uint8).tobytes()

    def info_block(self):
        return struct.pack("<iiidI", 0, 0, int(self.ale.lives()), self.score, self.frames)

    def reset(self, seed):
        if seed is not None:
            self.seed(seed)
        self.ale.reset_game()
        self.frames = 0
        for _ in range(int(self.rng.integers(1, self.noop_max + 1))):
            self.ale.act(self.minimal[0])
            self.frames += 1
            if self.ale.game_over(with_truncation=False):
                self.ale.reset_game()
                self.frames = 0
        self.ale.getScreenRGB(self.buf[0])
        self.buf[1].fill(0)
        self.score = 0.0
        return self.obs()

    def step(self, action):
        a = self.minimal[action]
        reward, over = 0.0, False
        for t in range(self.frame_skip):
            reward += self.ale.act(a)
            self.frames += 1
            over = self.ale.game_over(with_truncation=False)
            if over or self.frames >= self.max_frames:
                break
            if t == self.frame_skip - 2:
                self.ale.getScreenRGB(self.buf[1])
            elif t == self.frame_skip - 1:
                self.ale.getScreenRGB(self.buf[0])
        self.score += reward
        done = over or self.frames >= self.max_frames
        return float(reward), bool(done), bool(over), self.obs()


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("kind", choices=["crafter", "atari"])
    p.add_argument("--game", default="breakout", help="ALE ROM id (atari)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--length", type=int, default=10_000, help="Crafter episode length")
    p.add_argument("--size", type=int, default=64, help="Atari frame size")
    args = p.parse_args()

    # The protocol owns the original stdout; anything printed afterwards goes to stderr.
    proto = os.fdopen(os.dup(1), "wb", buffering=1 << 16)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    inp = os.fdopen(os.dup(0), "rb", buffering=0)

    if args.kind == "crafter":
        env = CrafterWorker(args.seed, args.length or None)
    else:
        env = AtariWorker(args.game, args.seed, size=args.size)

    def send(body):
        proto.write(struct.pack("<I", len(body)))
        proto.write(body)
        proto.flush()

    def read_exact(n):
        out = bytearray()
        while len(out) < n:
            chunk = inp.read(n - len(out))
            if not chunk:
                return None
            out += chunk
        return bytes(out)

    h, w, c = env.shape
    send(
        b"H"
        + struct.pack("<HHHHHB", VERSION, h, w, c, len(env.actions), env.kind)
        + _names(env.actions)
        + _names(env.achievement_names)
        + _names(env.inventory_names)
    )
    while True:
        head = read_exact(4)
        if head is None:
            return  # the driver went away
        (n,) = struct.unpack("<I", head)
        body = read_exact(n)
        if body is None or not body:
            return
        tag, rest = body[:1], body[1:]
        if tag == b"Q":
            return
        if tag == b"R" and len(rest) == 9:
            has_seed, seed = struct.unpack("<BQ", rest)
            obs = env.reset(seed if has_seed else None)
            send(b"O" + obs + env.info_block())
        elif tag == b"S" and len(rest) == 4:
            (action,) = struct.unpack("<I", rest)
            if action >= len(env.actions):
                send(b"E" + ("action %d outside 0..%d" % (action, len(env.actions))).encode())
                continue
            reward, done, terminal, obs = env.step(action)
            send(b"T" + struct.pack("<dBB", reward, done, terminal) + obs + env.info_block())
        else:
            send(b"E" + ("unknown request %r (%d bytes)" % (tag, len(body))).encode())


if __name__ == "__main__":
    main()
