"""Image helpers for dashboards and reports: enlarged frames and attention overlays.

numpy and matplotlib only, so every layer may use them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

# Nearest-neighbour enlargement of the 96x96 frames so that videos and overlays
# stay legible on a dashboard.
VIEW_SCALE = 3


def enlarge(frames: np.ndarray, scale: int = VIEW_SCALE) -> np.ndarray:
    """``[..., H, W, C]`` -> ``[..., H*scale, W*scale, C]`` by pixel repetition."""
    return frames.repeat(scale, axis=-3).repeat(scale, axis=-2)


def overlay_attention(frame: np.ndarray, alpha: np.ndarray, strength: float = 0.6) -> np.ndarray:
    """Blend an attention map (``[H, W]`` in [0, 1]) over an RGB uint8 frame as a heat map."""
    from matplotlib import colormaps

    heat = colormaps["inferno"](np.clip(alpha, 0.0, 1.0))[..., :3] * 255.0
    blended = (1 - strength) * frame.astype(np.float32) + strength * heat
    return blended.clip(0, 255).astype(np.uint8)


def attention_figure(frames: np.ndarray, maps: np.ndarray, path: str | Path) -> Path:
    """Save a grid: one row per frame, the frame then each gate's overlay; returns ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows, gates = len(frames), maps.shape[1]
    fig, axes = plt.subplots(rows, gates + 1, figsize=(2.2 * (gates + 1), 2.2 * rows), squeeze=False)
    for r in range(rows):
        axes[r, 0].imshow(frames[r])
        axes[r, 0].set_title("frame", fontsize=8)
        for g in range(gates):
            axes[r, g + 1].imshow(overlay_attention(frames[r], maps[r, g]))
            axes[r, g + 1].set_title(f"gate {g + 1}", fontsize=8)
    for ax in axes.flat:
        ax.axis("off")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write_video(frames: np.ndarray, path: str | Path, fps: int = 25) -> Path:
    """Write ``[T, H, W, 3]`` uint8 frames as mp4 (or gif, by the suffix); returns ``path``."""
    import imageio.v2 as imageio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".gif":
        imageio.mimsave(path, list(frames), duration=1000 / fps, loop=0)
    else:
        imageio.mimsave(path, list(frames), fps=fps, macro_block_size=1)
    return path


def frame_strip(frames: np.ndarray, path: str | Path, count: int = 6, scale: int = 2) -> Path:
    """``count`` evenly spaced frames of an episode side by side, as one PNG; returns ``path``."""
    import imageio.v2 as imageio

    picks = np.linspace(0, len(frames) - 1, count).astype(int)
    gap = np.full((frames.shape[1] * scale, 4, 3), 255, dtype=np.uint8)
    row = [part for i in picks for part in (enlarge(frames[i], scale), gap)][:-1]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    imageio.imwrite(path, np.concatenate(row, axis=1))
    return path
