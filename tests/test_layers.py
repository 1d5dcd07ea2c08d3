"""The package's imports run one way down its layers, with no cycle (read with the standard library's
`ast`, every import counted, also those inside functions), and nothing puts a path on sys.path."""

import ast
import os

import pytest

PKG = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "anofjax")

# Bottom-up. A module may import from its own layer or a lower one.
LAYERS = [
    ("data", ("anofjax.data", "anofjax.cli", "anofjax.values")),
    ("simulator", ("anofjax.sim",)),
    ("sources", ("anofjax.sources",)),
    ("model core", ("anofjax.schedule", "anofjax.unet", "anofjax.diffusion")),
    ("scoring", ("anofjax.scoring", "anofjax.pooling", "anofjax.sharding", "anofjax.alarms")),
    ("methods", ("anofjax.methods", "anofjax.configs")),
    ("inference", ("anofjax.checkpoint", "anofjax.migrate", "anofjax.detector")),
    ("experiment", ("anofjax.train", "anofjax.evaluation", "anofjax.metrics", "anofjax.range_metrics",
                    "anofjax.config_validation", "anofjax.workdir", "anofjax.experiment", "anofjax.selection",
                    "anofjax.online", "anofjax.online_eval", "anofjax.online_long", "anofjax.online_selection",
                    "anofjax.export", "anofjax.replay",
                    "anofjax.entries", "anofjax.compare", "anofjax.staleness", "anofjax.report", "anofjax.pool_fit", "anofjax.budget")),
    ("deployment", ("anofjax.deploy", "anofjax.iree_build", "anofjax.robot_scorer")),
]


def _modules() -> dict:
  out = {}
  for dirpath, _, files in os.walk(PKG):
    for f in files:
      if f.endswith(".py"):
        path = os.path.join(dirpath, f)
        name = os.path.relpath(path[:-3], os.path.dirname(PKG)).replace(os.sep, ".")
        out[name[:-len(".__init__")] if name.endswith(".__init__") else name] = path
  return out


def _imports(name: str, path: str, modules: dict) -> set:
  tree = ast.parse(open(path).read())
  package = name if path.endswith("__init__.py") else name.rsplit(".", 1)[0]
  found = set()
  for node in ast.walk(tree):
    if isinstance(node, ast.Import):
      found |= {a.name for a in node.names}
    elif isinstance(node, ast.ImportFrom):
      base = node.module or ""
      if node.level:
        parts = package.split(".")
        base = ".".join(parts[:len(parts) - node.level + 1] + ([node.module] if node.module else []))
      found |= {f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names}
  return {m for m in found if m in modules and m != name}


def _layer(name: str) -> int:
  for rank, (_, prefixes) in enumerate(LAYERS):
    if any(name == p or name.startswith(p + ".") for p in prefixes):
      return rank
  raise AssertionError(f"{name} is in no layer of tests/test_layers.py: add it where it belongs")


@pytest.fixture(scope="module")
def graph():
  modules = _modules()
  return {m: _imports(m, p, modules) for m, p in modules.items()}


def test_no_module_imports_from_a_higher_layer(graph):
  up = [f"{a} ({LAYERS[_layer(a)][0]}) -> {b} ({LAYERS[_layer(b)][0]})" for a, deps in graph.items()
        if a != "anofjax" for b in deps if b != "anofjax" and _layer(b) > _layer(a)]
  assert not up, "imports that run up the layers:\n" + "\n".join(sorted(up))


def test_the_import_graph_has_no_cycle(graph):
  state, stack = {}, []

  def visit(m):
    state[m] = "open"
    stack.append(m)
    for d in sorted(graph[m]):
      if state.get(d) == "open":
        raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(d):] + [d]))
      if d not in state:
        visit(d)
    stack.pop()
    state[m] = "done"

  for m in sorted(graph):
    if m not in state:
      visit(m)


def test_the_package_never_edits_sys_path():
  for name, path in _modules().items():
    assert "sys.path" not in open(path).read(), f"{name} edits sys.path"
