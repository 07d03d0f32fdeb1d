"""A picture of what the network sees: a grid of depth and intensity maps per class of a store.

Each class gets two rows (depth above, intensity below) of up to `per_class` of its non-empty samples,
spread over the range of point counts (densest first) or drawn at random. Empty pixels are black;
depth uses a reversed colour map scaled per map from its nearest points over a few metres (near = red,
farther = blue), intensity a grey ramp on [0, 1].
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from frustum.store import SampleStore


def choose_samples(
    store: SampleStore, per_class: int, seed: int = 0, pick: str = "spread"
) -> dict[str, np.ndarray]:
    """{class name: up to per_class indices of non-empty samples}.

    pick: "spread" (evenly spaced ranks by point count, densest first: the clearest examples and the
    sparse tail side by side) or "random" (seeded draw, in store order)."""
    if pick not in ("spread", "random"):
        raise ValueError(f"preview pick must be 'spread' or 'random', got {pick!r}")
    rng = np.random.default_rng(seed)
    empty = store.table["empty"]
    out: dict[str, np.ndarray] = {}
    for c, name in enumerate(store.class_names):
        idx = np.flatnonzero((store.labels == c) & ~empty)
        if len(idx) > per_class:
            if pick == "random":
                idx = np.sort(rng.choice(idx, per_class, replace=False))
            else:
                by_points = idx[np.argsort(-store.table["n_points"][idx], kind="stable")]
                idx = by_points[np.unique(np.linspace(0, len(idx) - 1, per_class).round().astype(int))]
        elif pick == "spread":
            idx = idx[np.argsort(-store.table["n_points"][idx], kind="stable")]
        out[name] = idx
    return out


def draw_preview(
    store: SampleStore,
    out: str | Path,
    per_class: int = 8,
    seed: int = 0,
    depth_range: float = 8.0,
    pick: str = "spread",
) -> Path:
    """Write the grid PNG to `out`; returns the path. Classes without samples get an empty row.

    depth_range: metres of depth spanned by the colour map of each depth panel, from its nearest
    points on."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    chosen = choose_samples(store, per_class, seed, pick)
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
