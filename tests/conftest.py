"""Make the package importable from a source checkout without installing it; run the tests
that start another Taichi runtime last; under pytest-xdist (``-n N``), give each worker a
fixed share of the test files."""

import json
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


@pytest.fixture
def exact_math():
    """Runtimes without LLVM fast-math for the test, then back to the default."""
    from ti_swdvib import runtime
    old = runtime.options()["fast_math"]
    runtime.configure(fast_math=False)
    yield
    runtime.configure(fast_math=old)


#: seconds each test file takes in the default suite, by file name (tests/data/
#: file_seconds.json: warm kernel cache, 2-core Zen 3 EPYC VM, -n 2; 0: only slow, gpu or
#: skipped tests); only the split between xdist workers reads them, so a stale figure costs
#: balance, never a result
FILE_SECONDS = json.loads((Path(__file__).parent / "data" / "file_seconds.json").read_text())


def pytest_addoption(parser):
    parser.addoption("--file-seconds", metavar="PATH", default=None,
                     help="write each test file's seconds in this run (set-up, call and "
                          "tear-down of its tests; 0 for files that ran none) as JSON to "
                          "PATH: tests/data/file_seconds.json holds the xdist split's")


_RAN: dict = {}  # test file name -> seconds in this run (--file-seconds)


def pytest_runtest_logreport(report):
    """Sum each file's test durations (in a worker's controller too: xdist passes the
    workers' reports on)."""
    name = Path(report.nodeid.split("::")[0]).name
    _RAN[name] = _RAN.get(name, 0.0) + report.duration


def pytest_sessionfinish(session):
    path = session.config.getoption("--file-seconds")
    if path is None or hasattr(session.config, "workerinput"):  # the controller writes
        return
    files = sorted(p.name for p in Path(__file__).parent.glob("test_*.py"))
    table = {f: round(_RAN.get(f, 0.0), 2) for f in files}
    tmp = Path(f"{path}.tmp")
    tmp.write_text(json.dumps(table, indent=1) + "\n")
    tmp.replace(path)  # atomic: the split never reads half a table


def split_files(files, n, seconds=FILE_SECONDS, default=2.0):
    """Test files into n lists of about equal time, the longest first onto the least loaded
    worker (ties by name): the same files give the same split on every run."""
    def cost(f):
        return seconds.get(Path(f).name, default)

    load = [0.0] * n
    share = [[] for _ in range(n)]
    for f in sorted(set(files), key=lambda f: (-cost(f), f)):
        i = min(range(n), key=lambda i: (load[i], i))
        load[i] += cost(f)
        share[i].append(f)
    return share


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_make_scheduler(config, log):
    """With ``-n N`` (pytest-xdist), each worker runs a fixed share of whole test files in
    collection order, instead of xdist's load balancing, which deals tests out as workers
    free up, so that a worker's sequence of tests changes from run to run. Taichi keys its
    kernel cache by the ids of the fields a kernel reads, and those follow the order the
    process made its fields in: a worker on another sequence misses the cache and
    compiles (docs/measurements.md)."""
    if config.getoption("dist") != "load":
        return None  # an explicit --dist mode keeps its own scheduling
    from xdist.scheduler import EachScheduling

    class FileShareScheduling(EachScheduling):
        def schedule(self):
            assert self.collection_is_completed
            share = split_files([nodeid.split("::")[0] for collection in
                                 self.node2collection.values() for nodeid in collection],
                                self.numnodes)
            for node, pending in self.node2pending.items():
                if node in self._started:
                    continue
                index = int(node.gateway.id.lstrip("gw"))
                if not pending and index < self.numnodes:  # one of the first n: its share
                    mine = set(share[index])  # indices into this worker's own collection
                    pending[:] = [i for i, nodeid in enumerate(self.node2collection[node])
                                  if nodeid.split("::")[0] in mine]
                # a worker that replaces a crashed one came with the crashed one's rest
                if pending:
                    node.send_runtest_some(pending)
                node.shutdown()
                self._started.append(node)

    return FileShareScheduling(config, log)
