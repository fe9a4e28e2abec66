"""A SIGTERM or Ctrl-C never tears a log record: it is deferred to the end of the write.

The signal is raised halfway through writing a message record: a profile hook fires it on entry to
the writer's own record append (``LogWriter._append_message``, which writes every message of an
unchunked log) or, where mcap builds the record (``add_message``), on its first ``write8``. Inside
mcap's record builder is where an unlucky SIGTERM landed in a CI run: the footer then followed half a
record and the whole log read as truncated.
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from tvpomdp_hil import interrupts
from tvpomdp_hil.mcaplog.reader import read_log
from tvpomdp_hil.mcaplog.writer import LogWriter


@pytest.fixture
def deferring() -> Iterator[None]:
    """The deferring handlers installed from the defaults (whatever earlier tests left behind)."""
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        assert set(interrupts.install()) == {signal.SIGINT, signal.SIGTERM}
        yield
    finally:
        interrupts.restore(saved)


def _raise_sigterm_inside_next_record() -> None:
    """Send SIGTERM to ourselves inside the next record's write (mid-record)."""

    def hook(frame, event, arg):  # noqa: ANN001 - sys.setprofile signature
        code = frame.f_code
        if event == "call" and ((code.co_name == "write8" and "mcap" in code.co_filename)
                                or (code.co_name == "_append_message" and code.co_filename.endswith("writer.py"))):
            sys.setprofile(None)
            signal.raise_signal(signal.SIGTERM)

    sys.setprofile(hook)


def _write_interrupted_log(path: Path) -> bool:
    """Write 10 records, SIGTERM inside the 5th; return whether KeyboardInterrupt reached us."""
    interrupted = False
    with LogWriter(path) as log:
        for i in range(10):
            if i == 4:
                _raise_sigterm_inside_next_record()
            try:
                log.write("/test/record", {"i": i}, 1_000_000 + i)
            except KeyboardInterrupt:
                interrupted = True
            finally:
                sys.setprofile(None)
        log.add_metadata("summary", {"records": 10})
    return interrupted


def test_sigterm_inside_a_record_is_deferred_to_its_end(tmp_path: Path, deferring: None) -> None:
    path = tmp_path / "deferred.mcap"
    assert _write_interrupted_log(path), "the stop request was lost"
    records, reader = read_log(path)
    assert not reader.truncated, reader.report.error
    assert [r.data["i"] for r in records if r.topic == "/test/record"] == list(range(10))
    assert reader.metadata["summary"] == {"records": "10"}


def test_control_an_immediate_keyboardinterrupt_tears_the_record(tmp_path: Path) -> None:
    """Without the deferring handler the same signal corrupts the log: the test above can fail."""

    def immediate(signum, frame):  # noqa: ANN001
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, immediate)
    try:
        path = tmp_path / "torn.mcap"
        assert _write_interrupted_log(path)
    finally:
        signal.signal(signal.SIGTERM, previous)
    records, reader = read_log(path)
    assert reader.truncated or [r.data["i"] for r in records if r.topic == "/test/record"] != list(range(10))


def test_critical_sections_nest_and_raise_once_at_the_outermost_end(deferring: None) -> None:
    with pytest.raises(KeyboardInterrupt):
        with interrupts.critical:
            with interrupts.critical:
                signal.raise_signal(signal.SIGTERM)
                assert interrupts.stop_pending()
            assert interrupts.stop_pending()  # still inside the outer section
    assert not interrupts.stop_pending()


def test_an_exception_in_flight_goes_first_and_the_stop_follows(deferring: None) -> None:
    with pytest.raises(ValueError):
        with interrupts.critical:
            signal.raise_signal(signal.SIGTERM)
            raise ValueError("the original error")
    assert interrupts.stop_pending()
    with pytest.raises(KeyboardInterrupt):
        with interrupts.critical:
            pass


def test_outside_a_critical_section_the_stop_is_immediate(deferring: None) -> None:
    with pytest.raises(KeyboardInterrupt):
        signal.raise_signal(signal.SIGINT)
        for _ in range(1000):  # the handler runs at the next bytecode boundary
            pass


def test_other_threads_pass_through_critical_untouched(deferring: None) -> None:
    seen: list[bool] = []

    def worker() -> None:
        with interrupts.critical:
            seen.append(interrupts.stop_pending())

    t = threading.Thread(target=worker)
    t.start()
    t.join(timeout=5)
    assert seen == [False]
    with pytest.raises(KeyboardInterrupt):  # the main thread's sections are unaffected
        with interrupts.critical:
            signal.raise_signal(signal.SIGTERM)


def test_install_leaves_a_custom_handler_alone() -> None:
    def mine(signum, frame):  # noqa: ANN001
        pass

    previous = signal.signal(signal.SIGTERM, mine)
    try:
        replaced = interrupts.install()
        try:
            assert signal.SIGTERM not in replaced
            assert signal.getsignal(signal.SIGTERM) is mine
        finally:
            interrupts.restore(replaced)
    finally:
        signal.signal(signal.SIGTERM, previous)
