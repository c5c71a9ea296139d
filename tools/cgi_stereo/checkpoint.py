"""Loading and saving checkpoints in the release's format.

The authors save ``{'model': state_dict}`` from a ``DataParallel`` wrapper, so
every key carries a ``module.`` prefix.
"""

import torch

PREFIX = "module."


def strip_prefix(state: dict) -> dict:
    """Remove the DataParallel ``module.`` prefix where present."""
    return {(k[len(PREFIX):] if k.startswith(PREFIX) else k): v for k, v in state.items()}


def load_release_checkpoint(model: torch.nn.Module, path: str) -> None:
    """Load a release checkpoint (or a bare state dict) with ``strict=True``."""
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    state = ckpt["model"] if isinstance(ckpt, dict) and "model" in ckpt else ckpt
    model.load_state_dict(strip_prefix(state), strict=True)


def save_release_checkpoint(model: torch.nn.Module, path: str, **extra) -> None:
    """Save ``model`` exactly the way the release does (prefixed keys under 'model')."""
    state = {PREFIX + k: v for k, v in model.state_dict().items()}
    torch.save({"model": state, **extra}, path)
