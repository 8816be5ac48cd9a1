"""Build hook: the shipped model goes into the wheel as package data of ``odonetd``.

``models/`` stays the one place where the model lives in the source tree (the training and
evaluation tools write and read it there). A regular, non-editable build copies the two files
the daemon loads into ``odonetd/models/`` of the build, where
:func:`odonetd.core.resolve_path` finds them through :mod:`importlib.resources` when a relative
model path (the default ``models/odonet.onnx``) is neither beside the config file nor in a
source tree. An editable install reads ``models/`` of the source tree and copies nothing.
Everything else about the package is declared in pyproject.toml.
"""

from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent
MODEL_FILES = ("odonet.onnx", "odonet.json")  # the network and the card the daemon checks it against


class BuildPyWithModel(build_py):
    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return
        dest = Path(self.build_lib) / "odonetd" / "models"
        self.mkpath(str(dest))
        for name in MODEL_FILES:
            src = HERE / "models" / name
            if not src.is_file():
                raise FileNotFoundError(f"{src}: shipped model file missing; the wheel would install no model")
            self.copy_file(str(src), str(dest / name))


setup(cmdclass={"build_py": BuildPyWithModel})
