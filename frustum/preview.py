"""A picture of what the network sees: a grid of depth and intensity maps per class of a store.

Each class gets two rows (depth above, intensity below) of up to `per_class` samples, drawn at random
(seeded) among its non-empty samples. Empty pixels are black; depth uses a reversed colour
map scaled per map from its nearest points over a few metres (near = red, farther = blue), intensity a
grey ramp on [0, 1].
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from frustum.store import SampleStore


def choose_samples(store: SampleStore, per_class: int, seed: int = 0) -> dict[str, np.ndarray]:
    """{class name: up to per_class sample indices (non-empty ones, random, sorted)}."""
    rng = np.random.default_rng(seed)
    empty = store.table["empty"]
    out: dict[str, np.ndarray] = {}
    for c, name in enumerate(store.class_names):
        idx = np.flatnonzero((store.labels == c) & ~empty)
        if len(idx) > per_class:
            idx = np.sort(rng.choice(idx, per_class, replace=False))
        out[name] = idx
    return out


def draw_preview(
    store: SampleStore, out: str | Path, per_class: int = 8, seed: int = 0, depth_range: float = 8.0
) -> Path:
    """Write the grid PNG to `out`; returns the path. Classes without samples get an empty row.

    depth_range: metres of depth spanned by the colour map of each depth panel, from its nearest
    points on."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    chosen = choose_samples(store, per_class, seed)
    names = list(chosen)
    ncols = max(1, max((len(v) for v in chosen.values()), default=1))
    nrows = 2 * len(names)
    fig, axes = plt.subplots(
        nrows, ncols, figsize=(1.6 * ncols + 1.2, 1.7 * nrows), squeeze=False, facecolor="white"
    )
    depth_cmap = plt.get_cmap("turbo_r").with_extremes(bad="black")
    gray = plt.get_cmap("gray").with_extremes(bad="black")
    for r, name in enumerate(names):
        idx = chosen[name]
        for c in range(ncols):
            ax_d, ax_i = axes[2 * r, c], axes[2 * r + 1, c]
            for ax in (ax_d, ax_i):
                ax.set_xticks([])
                ax.set_yticks([])
            if c >= len(idx):
                ax_d.axis("off")
                ax_i.axis("off")
                if c == 0:
                    ax_d.text(0.5, 0.5, "no samples", ha="center", va="center", fontsize=8)
                continue
            i = int(idx[c])
            m = np.asarray(store.maps[i], dtype=np.float32)
            d = np.ma.masked_equal(m[0], 0.0)
            # Colour range: the nearest points (2nd percentile) plus `depth_range` metres, so the object
            # stands out against what lies behind it (farther points saturate to the far colour).
            lo = float(np.percentile(d.compressed(), 2)) if d.count() else 0.0
            hi = lo + depth_range / float(store.normalisers["depth_max"])
            ax_d.imshow(d, cmap=depth_cmap, vmin=lo, vmax=hi, interpolation="nearest")
            ax_i.imshow(
                np.ma.masked_where(m[0] == 0, m[1]), cmap=gray, vmin=0, vmax=1, interpolation="nearest"
            )
            row = store.table[i]
            ax_d.set_title(f"{row['frame_id']} n={int(row['n_points'])}", fontsize=7)
            if np.isfinite(row["distance"]):
                ax_i.set_title(f"d={row['distance']:.1f} m", fontsize=7)
        axes[2 * r, 0].set_ylabel(f"{name}\ndepth", fontsize=8)
        axes[2 * r + 1, 0].set_ylabel(f"{name}\nintensity", fontsize=8)
        for ax in (axes[2 * r, 0], axes[2 * r + 1, 0]):
            ax.axis("on")
            ax.set_xticks([])
            ax.set_yticks([])
    src = store.path.name if store.path is not None else "store"
    fig.suptitle(
        f"{src}: {len(store)} samples, S={store.size}, setting {store.meta.get('setting')}", fontsize=9
    )
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
