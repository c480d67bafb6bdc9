"""The layout docs/ARCHITECTURE.md draws: no import cycle in ctrlc_core, no arrow back up (data/
below the routes, evaluation and training; the training payloads below both the engine and the
preview store), and the core never imports a viewer. Checked on the source, import by import,
module-level and deferred (inside functions) alike."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORE = ROOT / "ctrlc_core"


def _modules() -> dict[str, Path]:
    out = {}
    for p in CORE.rglob("*.py"):
        parts = p.relative_to(ROOT).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    return out


def imports(deferred: bool = True) -> dict[str, set]:
    """module -> the ctrlc_core modules it imports (``deferred``: also imports inside functions)."""
    mods = _modules()
    edges = {}
    for name, path in mods.items():
        package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        tree = ast.parse(path.read_text())
        nodes = ast.walk(tree) if deferred else tree.body
        found = set()
        for node in nodes:
            targets = []
            if isinstance(node, ast.ImportFrom):
                base = package.split(".")[: len(package.split(".")) - node.level + 1] if node.level else []
                module = ".".join(base + ([node.module] if node.module else []))
                targets = [module] + [f"{module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            found |= {t for t in targets if t in mods and t != name}
        edges[name] = found
    return edges


def _third_party(path: Path) -> set:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            names.add(node.module.split(".")[0])
    return names


def test_no_import_cycle():
    edges = imports(deferred=False)
    state, cycles = {}, []

    def visit(n, stack):
        state[n] = "open"
        for m in sorted(edges[n]):
            if state.get(m) == "open":
                cycles.append(stack[stack.index(m):] + [m])
            elif m not in state:
                visit(m, stack + [m])
        state[n] = "done"

    for n in sorted(edges):
        if n not in state:
            visit(n, [n])
    assert cycles == []


def test_no_arrow_back_up():
    above_data = ("ctrlc_core.calibrate", "ctrlc_core.network_calibrator", "ctrlc_core.evaluate", "ctrlc_core.report",
                  "ctrlc_core.train")
    edges = imports(deferred=True)
    up = {n: sorted(t for t in ts if t.startswith(above_data)) for n, ts in edges.items() if n.startswith("ctrlc_core.data")}
    assert {n: ts for n, ts in up.items() if ts} == {}
    # the hook payloads sit below the engine and the preview store, which import them
    assert edges["ctrlc_core.train.events"] <= {"ctrlc_core.camera", "ctrlc_core.calibration"}
    assert "ctrlc_core.train.engine" not in edges["ctrlc_core.train.previews"]


def test_the_core_never_imports_a_viewer_and_light_modules_stay_light():
    mods = _modules()
    viewers = {n: sorted(_third_party(p) & {"rerun", "viser"}) for n, p in mods.items()}
    assert {n: v for n, v in viewers.items() if v} == {}
    for light in ("ctrlc_core.train.config", "ctrlc_core.train.events", "ctrlc_core.report", "ctrlc_core.data.splits"):
        assert "torch" not in _third_party(mods[light]), light


def test_one_label_pipeline():
    """The dataset, the benchmark builder and the stepper label through ``labels.pseudo_vp_trace``;
    nothing outside labels.py calls the lower-level ``trace_labels`` (benchmarks of it aside)."""
    callers = []
    for folder in ("ctrlc_core", "ctrlc_viz", "apps"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            if path == CORE / "labels.py":
                continue
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Call):
                    name = getattr(node.func, "attr", None) or getattr(node.func, "id", None)
                    if name == "trace_labels":
                        callers.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert callers == []
    users = {p.relative_to(ROOT).as_posix() for p in [CORE / "data" / "dataset.py", CORE / "data" / "benchmark_builder.py",
                                                      ROOT / "apps" / "label_stepper.py"] if "pseudo_vp_trace(" in p.read_text()}
    assert users == {"ctrlc_core/data/dataset.py", "ctrlc_core/data/benchmark_builder.py", "apps/label_stepper.py"}
