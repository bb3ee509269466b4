"""The dashboard's modules import one another without a circle (issue 22): every page and
component stands on the modules below it, and none imports the entry module (main.tsx).
The graph is read from the sources' relative imports, as the bundler resolves them."""

from __future__ import annotations

import re
from pathlib import Path

from server.web import WEB_ROOT

#: ``import … from "./x"``, ``export … from "../y"`` and ``import "./z.css"``.
IMPORT = re.compile(r"""^\s*(?:import|export)\b[^"'`;]*?["'](\.{1,2}/[^"']+)["']""", re.M)
SUFFIXES = (".ts", ".tsx", ".d.ts")


def import_graph(src: Path) -> dict[str, set[str]]:
    """Each module under ``src`` (path relative to it) → the modules it imports there."""
    graph: dict[str, set[str]] = {}
    for path in sorted(src.rglob("*")):
        if path.suffix not in (".ts", ".tsx"):
            continue
        targets: set[str] = set()
        for spec in IMPORT.findall(path.read_text()):
            base = (path.parent / spec).resolve()
            for candidate in (base, *(base.with_name(base.name + s) for s in SUFFIXES),
                              *(base / f"index{s}" for s in SUFFIXES)):  # fmt: skip
                if candidate.is_file() and candidate.suffix in (".ts", ".tsx"):
                    targets.add(candidate.relative_to(src.resolve()).as_posix())
                    break
        graph[path.resolve().relative_to(src.resolve()).as_posix()] = targets
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import circles of ``graph``, each once, as the modules around it."""
    found: list[list[str]] = []
    seen: set[frozenset[str]] = set()
    state: dict[str, int] = {}  # 1 on the path, 2 done

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                ring = path[path.index(nxt) :]
                if frozenset(ring) not in seen:
                    seen.add(frozenset(ring))
                    found.append([*ring, nxt])
            elif state.get(nxt) is None:
                visit(nxt, path)
        path.pop()
        state[node] = 2

    for node in sorted(graph):
        if state.get(node) is None:
            visit(node, [])
    return found


def test_the_reader_finds_a_circle_and_its_absence(tmp_path: Path) -> None:
    """Hand-made trees: a → b → c → a is one circle; a → b, a → c, b → c is none."""
    (tmp_path / "pages").mkdir()
    (tmp_path / "a.tsx").write_text('import { B } from "./pages/b";\nimport "./style.css";\n')
    (tmp_path / "pages" / "b.tsx").write_text('export { C } from "../c";\n')
    (tmp_path / "c.ts").write_text('import type { A } from "./a";\n')
    graph = import_graph(tmp_path)
    assert graph == {"a.tsx": {"pages/b.tsx"}, "pages/b.tsx": {"c.ts"}, "c.ts": {"a.tsx"}}
    assert circles(graph) == [["a.tsx", "pages/b.tsx", "c.ts", "a.tsx"]]
    (tmp_path / "c.ts").write_text("export const C = 1;\n")
    (tmp_path / "a.tsx").write_text('import { B } from "./pages/b";\nimport { C } from "./c";\n')
    assert circles(import_graph(tmp_path)) == []


def test_the_dashboard_has_no_import_circle() -> None:
    graph = import_graph(WEB_ROOT / "src")
    assert "main.tsx" in graph and len(graph) > 20, sorted(graph)  # the reader read the tree
    assert graph["main.tsx"] >= {"rigs.ts", "pages/live.tsx"}
    assert circles(graph) == []
    assert not [m for m, targets in graph.items() if "main.tsx" in targets]
