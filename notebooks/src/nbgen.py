"""Build a notebook from a list of ("md" | "code", source) cells; run this file's siblings.

Usage from a chapter script:  ``write(__file__, [("md", "..."), ("code", "...")])`` writes
``notebooks/<same stem>.ipynb`` without outputs, the shared header cell first.
"""
from __future__ import annotations

import sys
from pathlib import Path

import nbformat

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from pierflow.book import HEADER  # noqa: E402


def write(script: str, cells) -> Path:
    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    out = []
    first_md = [c for c in cells[:1] if c[0] == "md"]
    for kind, src in first_md:
        out.append(nbformat.v4.new_markdown_cell(src.strip()))
    out.append(nbformat.v4.new_code_cell(HEADER))
    for kind, src in cells[len(first_md):]:
        make = nbformat.v4.new_markdown_cell if kind == "md" else nbformat.v4.new_code_cell
        out.append(make(src.strip()))
    nb.cells = out
    path = Path(script).resolve().parents[1] / (Path(script).stem + ".ipynb")
    nbformat.write(nb, str(path))
    print(f"wrote {path}")
    return path
