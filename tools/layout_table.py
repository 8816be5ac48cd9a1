"""Print the layout of packages as a markdown table: module, the first sentence of its docstring, lines.

    python tools/layout_table.py odonetd firmware_protocol odonetlab

docs/architecture.md holds its output; run it again after moving code.
"""

from __future__ import annotations

import argparse
import ast
import re
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def first_sentence(doc: str | None) -> str:
    """The docstring up to its first full stop (or its first paragraph), on one line."""
    if not doc:
        return ""
    para = " ".join(doc.strip().split("\n\n")[0].split())
    for m in re.finditer(r"\.\s", para):
        if not re.search(r"\b(ch|eq|e\.g|i\.e|cf|sec|Fig|no)$", para[: m.start()]):
            return para[: m.start() + 1]
    return para


def rows(package: Path) -> list[tuple[str, str, int]]:
    out = []
    for path in sorted(package.rglob("*.py")):
        text = path.read_text()
        try:
            doc = ast.get_docstring(ast.parse(text))
        except SyntaxError as exc:
            raise SystemExit(f"layout_table: {path}: {exc}") from exc
        out.append((str(path.relative_to(REPO)), first_sentence(doc).replace("|", "\\|"), len(text.splitlines())))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("packages", nargs="+", help="package folders, relative to the repository")
    args = ap.parse_args(argv)
    print("| module | what it holds | lines |")
    print("| --- | --- | ---: |")
    for name in args.packages:
        package = REPO / name
        if not package.is_dir():
            print(f"layout_table: {package} is not a folder", file=sys.stderr)
            return 2
        total = 0
        for rel, what, n in rows(package):
            print(f"| `{rel}` | {what} | {n} |")
            total += n
        print(f"| **`{name}/`** | | **{total}** |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
