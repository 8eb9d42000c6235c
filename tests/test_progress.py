"""Progress output: plain lines at a bounded rate off a terminal, nothing when disabled."""

import io

from spacepose.progress import LineProgress, progress_bar


def test_lines_come_at_most_once_an_interval_and_once_at_the_end(monkeypatch):
    clock = iter(float(t) for t in range(1000))
    monkeypatch.setattr("spacepose.progress.time.monotonic", lambda: next(clock))
    stream = io.StringIO()
    bar = LineProgress(total=100, desc="generate", unit="frame", stream=stream, interval_s=10.0)
    for _ in range(100):  # one second of the fake clock per update
        bar.update(1)
    bar.close()
    lines = stream.getvalue().splitlines()
    assert 9 <= len(lines) <= 11  # one a 10 s interval over ~100 s, plus the last
    assert lines[-1].startswith("generate: 100/100 (100 %)")
    assert all("\r" not in line for line in lines)


def test_iterating_a_wrapped_iterable_counts_every_item_and_closes():
    stream = io.StringIO()
    items = list(LineProgress(range(7), desc="caching", stream=stream, interval_s=1e9))
    assert items == list(range(7))
    assert stream.getvalue() == stream.getvalue().splitlines()[0] + "\n"
    assert stream.getvalue().startswith("caching: 7/7 (100 %)")


def test_off_a_terminal_progress_bar_writes_lines_and_when_disabled_nothing(capsys):
    with progress_bar(total=3, desc="work", enabled=True) as bar:  # pytest's stderr is not a terminal
        bar.update(3)
    assert capsys.readouterr().err.startswith("work: 3/3")
    with progress_bar(total=3, desc="quiet", enabled=False) as bar:
        bar.update(3)
        bar.set_postfix(loss="1")
    assert list(progress_bar([1, 2], enabled=False)) == [1, 2]
    assert capsys.readouterr().err == ""
