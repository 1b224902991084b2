"""The layers hold (``accel`` <- ``traversal`` <- ``simt`` <- ``experiments``): no import runs back up, no
cycle joins modules, and no module imports another's underscore-private name (``scripts/import_graph.py``)."""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("import_graph", ROOT / "scripts" / "import_graph.py")
import_graph = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(import_graph)


@pytest.fixture(scope="module")
def graph():
    return import_graph.read_graph(ROOT)


def test_no_import_runs_back_up_a_layer(graph):
    assert import_graph.upward(graph[0]) == []


def test_no_cycle_joins_modules(graph):
    assert import_graph.cycles(graph[0]) == []


def test_no_module_imports_another_modules_private_name(graph):
    assert graph[1] == []


def test_the_reader_finds_an_upward_import_a_cycle_and_a_private_import(tmp_path):
    for layer in import_graph.LAYERS:
        (tmp_path / layer).mkdir()
        (tmp_path / layer / "__init__.py").write_text("")
    (tmp_path / "accel" / "low.py").write_text("def f():\n    from simt.high import g\n")
    (tmp_path / "simt" / "high.py").write_text("from .other import _hidden\n")
    (tmp_path / "simt" / "other.py").write_text("from . import high\n_hidden = 1\n")
    edges, private = import_graph.read_graph(tmp_path)
    assert import_graph.upward(edges) == [("accel.low", "simt.high")]
    assert import_graph.cycles(edges) == [["simt.high", "simt.other"]]
    assert private == [("simt.high", "simt.other", "_hidden")]
