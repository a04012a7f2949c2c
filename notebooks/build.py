"""Write notebooks/NN_*.ipynb from the percent-format chapters notebooks/src/NN_*.py (``make notebooks``).

The chapters are edited as scripts (``# %%`` code cells, ``# %% [markdown]`` cells) and jupytext
turns them into notebooks: outputs empty, kernelspec ``python3``, and each cell id derived from the
cell's content, so the same sources always give byte-identical notebooks (and editing one cell
changes one id).  ``tests/test_notebook_sources.py`` checks the committed notebooks against them.

    python notebooks/build.py                      # every chapter
    python notebooks/build.py notebooks/src/04_rectified_flow.py
"""
from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import jupytext
import nbformat

HERE = Path(__file__).resolve().parent
SOURCES = HERE / "src"
KERNELSPEC = {"display_name": "Python 3", "language": "python", "name": "python3"}


def chapters() -> list[Path]:
    """The chapter sources, in book order."""
    return sorted(SOURCES.glob("[0-9][0-9]_*.py"))


def notebook_path(source: Path) -> Path:
    return HERE / (source.stem + ".ipynb")


def read(source: Path) -> nbformat.NotebookNode:
    """The notebook of one percent-format source, without outputs, with deterministic cell ids."""
    nb = jupytext.read(source, fmt="py:percent")
    nb.metadata.pop("jupytext", None)
    nb.metadata["kernelspec"] = dict(KERNELSPEC)
    seen: dict[str, int] = {}
    for cell in nb.cells:
        if cell.cell_type == "code":
            cell.outputs = []
            cell.execution_count = None
        digest = hashlib.sha1(f"{cell.cell_type}\n{cell.source}".encode()).hexdigest()[:8]
        n = seen[digest] = seen.get(digest, -1) + 1
        cell.id = digest if n == 0 else f"{digest}-{n}"
    nbformat.validate(nb)
    return nb


def main(argv: list[str]) -> int:
    sources = [Path(a).resolve() for a in argv] or chapters()
    for source in sources:
        out = notebook_path(source)
        nbformat.write(read(source), str(out))
        print(f"wrote {out.relative_to(HERE.parent)}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
