"""The package's layering, read from the import statements: every subpackage imports
only from lower layers, and only through another package's public ``__init__``."""

from __future__ import annotations

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]

# lower number = lower layer; a package may import only from strictly lower layers
LAYERS = {
    "errors": 0, "compile_cache": 0,
    "io": 1,
    "config": 2, "aot": 2, "geometry": 2, "viz": 2, "classical": 2,
    "data": 3, "grp": 3, "ba": 3, "image": 3, "heuristics": 3,
    "metrics": 4, "osm": 4,
    "outputs": 5, "synth": 5,
    "net": 6, "baselines": 6,
    "slam": 7,
    "evaluate": 8,
    "cli": 9, "__main__": 10, "__init__": 10,
}  # fmt: skip


def _imports(path: pathlib.Path):
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module and (node.module == "jaxloc" or node.module.startswith("jaxloc.")):
            mods = [node.module] if node.module != "jaxloc" else [f"jaxloc.{a.name}" for a in node.names]
            yield from ((node.lineno, m) for m in mods)
        elif isinstance(node, ast.Import):
            yield from ((node.lineno, a.name) for a in node.names if a.name.startswith("jaxloc."))


def test_imports_run_down_the_layers_through_public_modules():
    bad = []
    for f in sorted((ROOT / "jaxloc").rglob("*.py")):
        own = f.relative_to(ROOT / "jaxloc").parts[0].removesuffix(".py")
        assert own in LAYERS, f"{own} has no layer"
        for line, mod in _imports(f):
            parts = mod.split(".")
            tgt = parts[1]
            if tgt == own:
                continue
            where = f"{f.relative_to(ROOT)}:{line} imports {mod}"
            if LAYERS.get(tgt, 99) >= LAYERS[own]:
                bad.append(where + " (not a lower layer)")
            if len(parts) > 2 and parts[2].startswith("_"):
                bad.append(where + " (another package's private module)")
    for top in ("eval", "train"):
        for f in sorted((ROOT / top).rglob("*.py")):
            bad += [f"{f.relative_to(ROOT)}:{line} imports {mod}" for line, mod in _imports(f) if any(p.startswith("_") for p in mod.split(".")[2:3])]
    assert not bad, "\n".join(bad)
