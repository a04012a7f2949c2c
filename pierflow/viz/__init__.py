"""The figures of the book, one module per part (matplotlib)."""
