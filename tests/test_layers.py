"""Imports run one way, from the edge down to the math (SPEC section 8), and no private name crosses a module."""

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

#: Folder of the source -> its module prefix.
SOURCES = {
    "btlt_ppl": "btlt_ppl",
    "models": "btlt_ppl.models",
    "validation": "btlt_ppl.validation",
    "paper_figures": "btlt_ppl.paper_figures",
}

#: Layer of a module, by its longest matching prefix.
LAYERS = {
    "btlt_ppl.inference": "math",
    "btlt_ppl.envs": "world",
    "btlt_ppl.learning": "learning",
    "btlt_ppl.models": "programs",
    "btlt_ppl.testing": "testing",
    "btlt_ppl.validation": "evidence",
    "btlt_ppl.paper_figures": "evidence",
    "btlt_ppl.report": "edge",
    "btlt_ppl.cli": "edge",
    "btlt_ppl.__main__": "edge",
}

#: What each layer may import from the package.
ALLOWED = {
    "math": {"math"},
    "world": {"world"},
    "learning": {"math", "world", "learning"},
    "programs": {"math", "programs"},
    "testing": {"testing"},
    "evidence": {"math", "world", "learning", "programs", "testing", "evidence"},
    "edge": {"math", "world", "learning", "programs", "testing", "evidence", "edge"},
}
#: The world may use the math layer's argument checks, not its statistics.
WORLD_MAY_USE = {"btlt_ppl.inference.checks"}
#: Third-party packages the math layer may import (SPEC section 8: jax, numpyro.distributions).
MATH_THIRD_PARTY = {"jax", "numpy", "numpyro.distributions"}


def layer_of(module: str):
    matches = [p for p in LAYERS if module == p or module.startswith(p + ".")]
    return LAYERS[max(matches, key=len)] if matches else None


def modules():
    """``(module name, path)`` of every source file, each folder read once (not through the links)."""
    for folder, prefix in SOURCES.items():
        base = ROOT / folder
        for path in sorted(base.rglob("*.py")):
            relative = path.relative_to(base)
            if folder == "btlt_ppl" and relative.parts[0] in SOURCES:
                continue  # the links to the three top-level folders
            parts = relative.with_suffix("").parts
            name = ".".join((prefix, *parts[:-1]) if parts[-1] == "__init__" else (prefix, *parts))
            yield name, path


def imports(name: str, path: Path):
    """``(imported module, imported names, line)`` of every import in a source file, made absolute."""
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, [], node.lineno
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            yield base, [a.name for a in node.names], node.lineno


MODULES = list(modules())


def test_every_source_file_is_found():
    names = {n for n, _ in MODULES}
    assert {"btlt_ppl.inference.localizer", "btlt_ppl.envs.keys", "btlt_ppl.validation.slip"} <= names


@pytest.mark.parametrize(("name", "path"), MODULES, ids=[n for n, _ in MODULES])
def test_imports_run_down_the_layers_only(name, path):
    own = layer_of(name)
    if own is None:  # the package root and the compatibility shims re-export every layer
        return
    wrong = []
    for target, names, line in imports(name, path):
        if not target.startswith("btlt_ppl"):
            if own == "math" and not any(target == t or target.startswith(t + ".") for t in MATH_THIRD_PARTY):
                if target.split(".")[0] not in sys.stdlib_module_names:
                    wrong.append(f"line {line}: the math layer imports {target}")
            continue
        full = [target] + [f"{target}.{n}" for n in names]
        layers = {layer_of(t) for t in full} - {None}
        if own == "world" and any(t.startswith("btlt_ppl.inference") for t in full):
            if target not in WORLD_MAY_USE:
                wrong.append(f"line {line}: the world imports {target}")
            continue
        if not layers <= ALLOWED[own] and target != "btlt_ppl":
            wrong.append(f"line {line}: {own} imports {target} ({', '.join(sorted(layers))})")
        if target == "btlt_ppl" and own != "edge":
            wrong.append(f"line {line}: {own} imports the package root")
    assert not wrong, "\n".join(wrong)


@pytest.mark.parametrize(("name", "path"), MODULES, ids=[n for n, _ in MODULES])
def test_no_private_name_is_imported_from_another_module(name, path):
    private = [
        f"line {line}: {target}.{n}"
        for target, names, line in imports(name, path)
        for n in names
        if n.startswith("_") and target.startswith("btlt_ppl") and name != "btlt_ppl"
    ]
    private += [
        f"line {line}: {target}"
        for target, _, line in imports(name, path)
        if any(part.startswith("_") and part != "__main__" for part in target.split(".")[1:])
        and name != "btlt_ppl"
    ]
    assert not private, "\n".join(private)
