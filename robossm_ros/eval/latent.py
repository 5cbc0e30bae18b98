"""Latent t-SNE of a prompt vs. the policy's own trajectory (paper Fig. 9).

The backbone is causal, so encoding [prompt demos + the recorded rollout] offline gives exactly the
per-step features the policy had online. The plot embeds prompt and rollout features together with
t-SNE: a policy that imitates its prompt traces a rollout path that follows the prompt's.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from robossm_ros.data.episode import Episode


def trajectory_features(policy, prompt: list[Episode], rollout: dict[str, np.ndarray],
                        language: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(features (T, d_model), segment (T,)): segment i < len(prompt) marks prompt demo i, -1 the rollout.

    Args:
        rollout: {"agentview": (T, H, W, 3) uint8, "wrist": ..., "proprio": (T, 9)} observed online.
    """
    av = np.concatenate([e.agentview for e in prompt] + [rollout["agentview"]])
    wr = np.concatenate([e.wrist for e in prompt] + [rollout["wrist"]])
    pr = np.concatenate([e.proprio for e in prompt] + [rollout["proprio"]]).astype(np.float32)
    seg = np.concatenate([np.full(len(e), i) for i, e in enumerate(prompt)]
                         + [np.full(len(rollout["proprio"]), -1)])
    batch = {"agentview": torch.from_numpy(av)[None], "wrist": torch.from_numpy(wr)[None],
             "proprio": torch.from_numpy(pr)[None]}
    if language is not None:
        batch["language"] = torch.as_tensor(language, dtype=torch.float32).reshape(1, -1)
    with torch.no_grad():
        feats = policy.encode(batch)[0].float().cpu().numpy()
    return feats, seg


def tsne_plot(features: np.ndarray, segment: np.ndarray, path: str | Path, title: str, seed: int = 0) -> Path:
    """2-D t-SNE of the features; prompt demos in blues, the rollout in red, time as marker alpha."""
    import matplotlib  # deferred: slow to import, and only the plots need it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred: after the back-end is chosen
    from sklearn.manifold import TSNE  # deferred: optional (only --tsne needs scikit-learn) and slow to import

    xy = TSNE(n_components=2, perplexity=min(30.0, max(5.0, len(features) / 20)), random_state=seed,
              init="pca").fit_transform(features)
    fig, ax = plt.subplots(figsize=(5, 5), dpi=120)
    demos = sorted(set(segment.tolist()) - {-1})
    for i in demos:
        m = segment == i
        ax.plot(xy[m, 0], xy[m, 1], "-", color=plt.cm.Blues(0.4 + 0.5 * i / max(1, len(demos))), lw=1,
                label=f"prompt demo {i + 1}")
    m = segment == -1
    ax.plot(xy[m, 0], xy[m, 1], "-", color="tab:red", lw=1.5, label="policy rollout")
    ax.scatter(xy[m][:1, 0], xy[m][:1, 1], color="tab:red", marker="o", zorder=3)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    ax.set_xticks([])
    ax.set_yticks([])
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
