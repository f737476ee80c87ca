"""Exports the constant tables the Rust Crafter renderer embeds (spec crafter.md §2.4).

numpy's vectorised exp differs from libm's in the last ulp for 63 of the vignette's 3087
values, and pixel truncation can expose that, so the vignette is taken from numpy itself.
Run from the repository root: `python tools/crafter_export_tables.py`.
"""
import numpy as np

xs, ys = np.meshgrid(np.linspace(-1, 1, 63), np.linspace(-1, 1, 49))
vignette = 1 - np.exp(-0.5 * (xs ** 2 + ys ** 2) / (0.5 ** 2)).T  # as engine.LocalView._vignette
assert vignette.shape == (63, 49)
with open('src/envs/crafter/vignette.bin', 'wb') as f:
    f.write(vignette.astype('<f8').tobytes())
print('wrote src/envs/crafter/vignette.bin', vignette.shape)
