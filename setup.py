"""The build's one addition to pyproject.toml: the shipped data/ goes into the wheel.

A wheel (or ``pip install .``) copies the reference checkpoints, the sample dataset and the
results JSON of ``data/`` into the package as ``pierflow/_data/``, so ``load_controller`` works
from an installed package with no checkout beside it (``pierflow.config.DATA_DIR`` says which
copy is used).  An editable install (``-e .``) keeps reading the checkout's ``data/``.
"""
import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent
SHIPPED = ("checkpoints/*.json", "checkpoints/*.safetensors", "sample_dataset.npz",
           "results/*.json", "results/deploy/*.json")


class BuildPyWithData(build_py):
    def run(self):
        super().run()
        if self.editable_mode:
            return
        dst = Path(self.build_lib) / "pierflow" / "_data"
        for pattern in SHIPPED:
            for src in sorted((HERE / "data").glob(pattern)):
                target = dst / src.relative_to(HERE / "data")
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(src, target)


setup(cmdclass={"build_py": BuildPyWithData})
