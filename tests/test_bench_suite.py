"""The sections of ``dpafsa bench``: in order, --quick skips end-to-end ones, yardsticks once."""

from dpafsa.bench import runs, suite
from dpafsa.bench.record import row


def _fake(name, calls):
    def run(y):
        calls.append(name)
        return [row(name, [1.0, 3.0], "s", "-", "naive", y.naive_run_s)]

    return run


def test_sections_run_in_order_and_quick_skips_end_to_end(monkeypatch):
    measured = []
    monkeypatch.setattr(runs, "bench_naive", lambda **kw: measured.append(kw) or {"median_s": 4.0})
    calls = []
    sections = [
        suite.Section("a", _fake("a", calls)),
        suite.Section("slow", _fake("slow", calls), end_to_end=True),
        suite.Section("b", _fake("b", calls)),
    ]
    rows = suite.run_benchmarks(repeats=4, sections=sections)
    assert [r["name"] for r in rows] == ["a", "slow", "b"] == calls
    assert measured == [{"repeats": 2}]  # the yardstick is measured once, for every section
    assert rows[0]["ratio"] == 2.0 and rows[0]["median"] == 2.0  # yardstick / median
    assert all("cpu" in r["host"] for r in rows)
    calls.clear()
    rows = suite.run_benchmarks(repeats=4, experiments=False, sections=sections)
    assert [r["name"] for r in rows] == ["a", "b"] == calls


def test_registered_sections_have_distinct_names():
    names = [s.name for s in suite.SECTIONS]
    assert len(names) == len(set(names)) and {"full_runs", "hil_cycle"} <= set(names)
