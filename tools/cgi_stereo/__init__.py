"""CGI-Stereo (Xu, Zhou, Yang, ICCV 2023) for this project's model tooling.

The network definition follows the authors' public release module by module, so
their published checkpoints load with ``strict=True`` (see ``checkpoint.py``).
"""

from .model import CGIStereo
from .checkpoint import load_release_checkpoint, save_release_checkpoint

__all__ = ["CGIStereo", "load_release_checkpoint", "save_release_checkpoint"]
