"""Make the package importable from a source checkout without installing it; run the tests
that start another Taichi runtime last."""

import sys
from pathlib import Path

import pytest

_ROOT = str(Path(__file__).resolve().parent.parent)
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)


def pytest_collection_modifyitems(config, items):
    """Tests marked ``own_runtime(kind)`` start a Taichi runtime other than the default (f32,
    exact math, a thread count, the CFG setting), which drops every pooled slot and its
    loaded kernels; they run last, grouped by kind, so the default runtime starts once and
    the tests after a switch do not load their kernels again (collection order otherwise)."""
    def kind(item):
        mark = item.get_closest_marker("own_runtime")
        return (0, "") if mark is None else (1, str(mark.args[0]) if mark.args else "")

    items[:] = sorted(items, key=kind)  # stable


@pytest.fixture(autouse=True)
def _runtime_switches_are_marked(request):
    """Fail a test of the default suite that starts another Taichi runtime
    (ti_swdvib.runtime.ensure with another precision, math mode, thread count or CFG
    setting) without the own_runtime mark: run among the others, it would make every later
    test load its kernels again (slow and gpu tests are not in that suite)."""
    from ti_swdvib import runtime
    before = runtime.epoch()
    yield
    exempt = any(request.node.get_closest_marker(m) for m in ("own_runtime", "slow", "gpu"))
    if before and runtime.epoch() != before and not exempt:
        pytest.fail("this test started another Taichi runtime: mark it "
                    "@pytest.mark.own_runtime(kind) (tests/conftest.py)", pytrace=False)
