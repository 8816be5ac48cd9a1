"""What this installation is: the package version and the model it would load (``odonetd --version``).

The model is the one the default configuration names (``speed.model.onnx_path``), found the way
the daemon finds it (:func:`odonetd.core.resolve_path`: beside the config, the source tree of an
editable install, the model a wheel ships, the working folder), and named by the sha256 of its
file, the same digest its card carries (``onnx_sha256``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from odonetd import __version__


@dataclass(frozen=True)
class ModelIdentity:
    """The model file a configuration resolves to and its sha256 (None: no such file)."""

    path: Path
    sha256: str | None


def model_identity(onnx_path: Path | None = None, config_dir: Path | None = None) -> ModelIdentity:
    """The model that ``onnx_path`` (default: the default configuration's) resolves to."""
    from odonetd.core import resolve_path
    from odonetd.speed.config import ModelConfig
    from odonetd.speed.model import sha256_file

    path = resolve_path(Path(onnx_path) if onnx_path is not None else ModelConfig().onnx_path, config_dir)
    if not path.is_file():
        return ModelIdentity(path, None)
    try:
        return ModelIdentity(path, sha256_file(path))
    except OSError:
        return ModelIdentity(path, None)


def version_text(model: ModelIdentity | None = None) -> str:
    """Two lines: ``odonetd VERSION`` and the model with its sha256 (or why there is none)."""
    m = model if model is not None else model_identity()
    shipped = f"sha256 {m.sha256}" if m.sha256 is not None else "not found"
    return f"odonetd {__version__}\nmodel {m.path} {shipped}"
