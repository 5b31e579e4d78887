"""The import graph of hdtf3d/ and pipelines/: no cycle, no upward arrow between layers.

Every import counts: module level, function-local and ``if TYPE_CHECKING:`` ones (an ``ast`` pass over
the files, as /work/shared/tools/structure.py does). The layers are those of docs/architecture.md
("Layers"); a module imports only from its own layer or lower ones.
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("hdtf3d", "pipelines")

#: layer of a module: the longest matching prefix wins (docs/architecture.md, "Layers")
LAYERS: dict[str, int] = {
    "hdtf3d": 0,  # top-level modules: types, errors, threads, progress, stage_timer, ...
    "hdtf3d.media": 1,
    "hdtf3d.face_model": 1,
    "hdtf3d.assets.registry": 1,
    "hdtf3d.perception": 2,
    "hdtf3d.encoders": 2,
    "hdtf3d.fitting": 3,
    "hdtf3d.shards": 3,
    "hdtf3d.assets": 4,
    "hdtf3d.viz": 4,
    "hdtf3d.quality": 4,
    "hdtf3d.train": 5,
    "hdtf3d.export": 5,
    "pipelines": 6,
    "hdtf3d.cli": 7,
    "hdtf3d.__main__": 7,
    "hdtf3d.entry": 7,  # the console script: signal handlers first, then the CLI
}
#: the package's __init__ holds only ``__version__`` and lazy re-exports of the shard reader: any
#: layer may import it, and its own (lazy, TYPE_CHECKING) imports are not layered
UNLAYERED = ("hdtf3d",)


def modules(root: Path = REPO) -> dict[str, Path]:
    """Dotted module name -> file, for every .py file under PACKAGES."""
    out: dict[str, Path] = {}
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            name = ".".join(path.relative_to(root).with_suffix("").parts)
            out[name.removesuffix(".__init__")] = path
    return out


def _owner(target: str, mods: dict[str, Path]) -> str | None:
    while target and target not in mods:
        target = target.rpartition(".")[0]
    return target or None


def imports(mods: dict[str, Path], precise: bool) -> dict[str, set[str]]:
    """Module -> first-party modules it imports (anywhere in the file). ``precise`` False counts
    ``from pkg import name`` as an import of ``pkg`` too (structure.py's rule, for the cycle check);
    True counts only ``pkg.name`` when that is a module."""
    graph: dict[str, set[str]] = {}
    for mod, path in mods.items():
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = mod.split(".")
                if node.level:
                    keep = len(base) - node.level + (1 if path.name == "__init__.py" else 0)
                    target = ".".join(base[:keep] + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                named = [f"{target}.{a.name}" for a in node.names]
                targets = named + [target] if not precise else [t if t in mods else target for t in named]
            for t in targets:
                owner = _owner(t, mods)
                if owner is not None and owner != mod:
                    deps.add(owner)
        graph[mod] = deps
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on.add(start)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    found.append(sorted(comp))
    return found


def layer(mod: str) -> int:
    """The layer of ``mod`` (longest prefix of LAYERS); a module no prefix names fails the test."""
    best = max((p for p in LAYERS if mod == p or mod.startswith(p + ".")), key=len, default=None)
    if best is None:
        raise AssertionError(f"{mod}: no layer in tests/test_structure.py LAYERS / docs/architecture.md")
    return LAYERS[best]


def upward(graph: dict[str, set[str]]) -> list[str]:
    """``a -> b`` for every import of a higher layer's module (the unlayered facade excepted)."""
    return [
        f"{a} (layer {layer(a)}) -> {b} (layer {layer(b)})"
        for a in sorted(graph)
        if a not in UNLAYERED
        for b in sorted(graph[a])
        if b not in UNLAYERED and layer(b) > layer(a)
    ]


def test_no_import_cycle() -> None:
    assert cycles(imports(modules(), precise=False)) == []


def test_no_upward_import() -> None:
    assert upward(imports(modules(), precise=True)) == []


def test_the_checks_catch_a_new_cycle_and_an_upward_arrow(tmp_path: Path) -> None:
    """A two-module loop and a fitting -> pipelines import, written into a scratch tree, are found."""
    for pkg in PACKAGES:
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "__init__.py").write_text("")
    (tmp_path / "hdtf3d" / "fitting").mkdir()
    (tmp_path / "hdtf3d" / "fitting" / "__init__.py").write_text("")
    (tmp_path / "hdtf3d" / "fitting" / "a.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from hdtf3d.fitting.b import X\n"
    )
    (tmp_path / "hdtf3d" / "fitting" / "b.py").write_text("def f():\n    from hdtf3d.fitting import a\n")
    (tmp_path / "hdtf3d" / "fitting" / "c.py").write_text("from pipelines.track import track_clip\n")
    (tmp_path / "pipelines" / "track.py").write_text("")
    mods = modules(tmp_path)
    assert cycles(imports(mods, precise=False)) == [["hdtf3d.fitting.a", "hdtf3d.fitting.b"]]
    assert upward(imports(mods, precise=True)) == [
        "hdtf3d.fitting.c (layer 3) -> pipelines.track (layer 6)"
    ]
